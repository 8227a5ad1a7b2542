"""softsmc: the control library (math only, no I/O)."""
