"""``python -m study simulate``: the paper's simulation study (Table 1's schemes, Table 2, Figures 3-8).

:mod:`.command` is the command line and the study's run; :mod:`.config` the study's settings
(:class:`~study.simulation.config.StudyConfig`); :mod:`.tables`, :mod:`.figures`, :mod:`.report`,
:mod:`.recording`, :mod:`.ablations` and :mod:`.effects` its outputs; :mod:`.sensitivity` reruns it once per
erratum or assumption alternative (``python -m study sensitivity``)."""
