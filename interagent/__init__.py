"""InterAgent: text-driven, physics-based control of two interacting humanoids."""

__version__ = "0.1.0"
