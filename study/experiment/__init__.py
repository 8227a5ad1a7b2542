"""``python -m study experiment`` and ``analyze-experiment``: the hardware experiment of section 5.3.

:mod:`.command` runs it on a rig (:mod:`.rig`: the simulated twin, a serial board, or a replayed log);
:mod:`.analysis` recomputes its table and Figures 10-12 from the logs."""
