"""arcpro-geo."""
