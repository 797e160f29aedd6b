"""Pictures: bird's-eye views of scenarios."""
