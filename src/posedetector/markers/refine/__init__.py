"""Corner refinements: OpenCV's and the project's fits (edge, template, model) behind one protocol,
by name in :data:`posedetector.markers.refine.registry.REGISTRY`."""
