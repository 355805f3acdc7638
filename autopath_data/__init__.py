"""AutoPath-Data: expert navigation data for learning AutoPath's goal-conditioned path prior."""

__version__ = "0.1.0"
