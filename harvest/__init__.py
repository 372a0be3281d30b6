"""harvest: close the data loop for UAV detection of objects on water."""

__version__ = "0.1.0"
