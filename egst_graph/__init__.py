"""EGST-Graph core: SE(2) geometry, config, sensor models, simulator, recordings, pipeline, CLI."""

__version__ = "0.1.0"
