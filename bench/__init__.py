"""The hairocl benchmark harness: ``python -m bench STAGE`` (see bench/__main__.py)."""
