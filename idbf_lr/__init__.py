"""idbf-lr: In-Distribution Barrier Functions as a LeRobot-compatible safety-filter toolkit."""

__version__ = "0.1.0"
