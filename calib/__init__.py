"""snowcal: calibrate DEM contact parameters of cohesive granular materials with LIGGGHTS."""

__version__ = "0.1.0"
