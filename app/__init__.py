"""moldclean: motion planning and CiA 402 streaming for a mold-cleaning gantry robot."""

__version__ = "0.1.0"
