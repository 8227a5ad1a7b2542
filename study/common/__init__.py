"""The pieces every pipeline shares: output folders and files (:mod:`.io`), the command-line runner and its
signal handling (:mod:`.cli`), the one error type (:mod:`.errors`), the process pool (:mod:`.parallel`), the
budget and disk checks (:mod:`.budget`) and the Rerun file helpers (:mod:`.rrd`). Nothing here imports a
pipeline."""
