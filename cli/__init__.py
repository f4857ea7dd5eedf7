"""The `calnet` command line: a thin typer layer over calnet_core."""
