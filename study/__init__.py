"""study: the pipelines (simulation study, hardware experiment)."""
