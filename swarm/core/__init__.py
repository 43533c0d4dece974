"""Pure maths on arrays: law, formation, controller, estimation, target motion, geometry."""
