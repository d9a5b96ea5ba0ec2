"""pa-compare: predictability-aware multi-agent motion planning (see README.md)."""
