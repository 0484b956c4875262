"""cornet: 6D pose of new objects from their CAD model and generic 3D corners (CorNet)."""

__version__ = "0.1.0"
