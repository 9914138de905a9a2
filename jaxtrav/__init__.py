"""jaxtrav: learned flipper control of tracked robots on terrain with missing data."""
__version__ = "0.1.0"
