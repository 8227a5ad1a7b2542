"""The hardware experiment's rig layer (section 5.3 of the paper).

One interface (:mod:`study.experiment.rig.interface`), opened by name through
:func:`study.experiment.rig.factory.open_rig`, and three backends: ``sim`` (the digital
twin of :mod:`study.experiment.rig.twin`), ``serial`` (a board speaking :mod:`study.experiment.rig.protocol`
over pyserial, or the firmware emulator of :mod:`study.experiment.rig.emulator` behind a pty)
and ``replay`` (a recorded log). :mod:`study.experiment.rig.loop` runs a softsmc controller on
any of them at a fixed rate with safety stops. See docs/experiment.md.
"""

