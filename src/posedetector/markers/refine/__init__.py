"""Corner refinements (edge fit, template fit, model fit)."""
