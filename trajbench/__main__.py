from trajbench.cli import app

app()
