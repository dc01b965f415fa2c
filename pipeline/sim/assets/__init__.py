"""Robot model files (a package so that setuptools ships pg70.urdf as package data)."""
