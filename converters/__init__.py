"""Dataset converters: nuScenes dataroots, ScenarioNet pickles, synthetic dataroots."""
