"""craneassist.policies."""
