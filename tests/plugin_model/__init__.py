"""A plug-in model package, as a user would write one (docs/extending.md): ``model.py``
holds the factory that ``trajbench train --model plugin_model.model:build`` calls."""
