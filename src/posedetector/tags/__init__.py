"""Print-ready markers: PNG images and SVG/PDF sheets at an exact size."""
