"""The bundled MJCF models, shipped as package data (see treeik.resources and README.md)."""
