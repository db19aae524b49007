"""The bundled scenario files, shipped as package data (see treeik.resources)."""
