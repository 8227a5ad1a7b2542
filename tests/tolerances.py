"""The tolerances of the test suite, named once, each with why it has that size.

Import them as ``from tests.tolerances import HAND_REL`` (the repository root is on the test
path: ``pythonpath`` in ``[tool.pytest.ini_options]``). A test that needs a new tolerance adds
it here with its reason; none is loosened to make a test pass.

float64 has a machine epsilon of 2.2e-16, so a relative 1e-15 is about 5 units in the last
place; the round-off tolerances below are multiples of it, the others are physical bands or timing
slack, each stated.
"""

# --- round-off: the same number computed twice --------------------------------------------

#: relative, a few ulp: a value that one libm call (a power, a cube root) must return to within
#: its documented accuracy, or a strict bound that only round-off of one product may cross
ULP_REL = 1e-15

#: absolute, for O(1) quantities that are equal (or zero) by construction, up to the round-off
#: of one or two operations on values of order 0.1..1
ROUNDOFF_ABS = 1e-15

#: relative, tens of ulp: a hand-written closed form of one equation (a plant term, a surface
#: value) against the kernel, evaluated in a different order of the same few operations
FORMULA_REL = 1e-14

#: relative, for hand-derived values of a short chain of float operations (metrics, quantiles,
#: refinement slopes, the chattering index): round-off of up to ~1e3 operations, no cancellation
HAND_REL = 1e-12

#: absolute companion of HAND_REL, for values that are zero or small (a time grid of 1e-3 s steps, a
#: slope that should vanish, an estimate re-integrated offline from the recorded inputs)
HAND_ABS = 1e-12

# --- two implementations of one computation ------------------------------------------------

#: relative: the same quantity through two algebraically equal formulas whose terms of different
#: size cancel (u = M tau + G and back, for tau up to 500 rad/s^2; the two sides of the switching
#: point sigma a 1e-12 step apart; a running sum against its recomputation from the stored series)
ALGEBRA_REL = 1e-9

#: absolute companion of ALGEBRA_REL, for results near zero where a relative bound means nothing
ALGEBRA_ABS = 1e-9

#: compiled (numba) loop against the pure-Python path (NUMBA_DISABLE_JIT=1) or the independent
#: benchmark loop: LLVM may fuse multiply-adds and reorder, and the few-ulp differences of one
#: step are carried through thousands of steps; also the least change an erratum variant must
#: make to u to count as an effect (closed-loop errata test)
JIT_RTOL = 1e-9

#: absolute floor of the compiled-vs-Python comparison, for signals that pass through zero
JIT_ATOL = 1e-12

#: the step-by-step runtime controller (DiscreteController, one Python call per sample) against
#: the compiled whole-run loop: same kernels, but state crosses the Python boundary each step
STEPWISE_RTOL = 1e-10

#: absolute floor of the stepwise comparison, for pressures (Pa) that pass through zero
STEPWISE_ATOL = 1e-9

# --- stored numbers ------------------------------------------------------------------------

#: relative: the reference metrics (tests/softsmc/data/reference_metrics.csv, 10 significant digits)
#: of 50 s runs must survive numba/LLVM and numpy versions, whose round-off differences grow along
#: a run and move the discrete metrics (reaching time, peaks) slightly; a modelling or erratum
#: change moves them by far more than 1e-4
REGRESSION_RTOL = 1e-4

# --- physical bands ------------------------------------------------------------------------

#: rad: settling band of the HOSM position estimate with Levant's homogeneous exponents, which
#: converges exactly in continuous time and so, at dt = 1e-4 s, to discretisation level
OBSERVER_BAND_Q = 1e-6

#: rad/s: settling band of the velocity estimate (one differentiation more: larger discrete residue)
OBSERVER_BAND_QDOT = 1e-3

#: rad/s^2: settling band of the disturbance estimate (two differentiations: the largest residue)
OBSERVER_BAND_DIST = 0.05

#: rad or rad/s: the largest error left in the tail of a settled observer run (after 2-3 s); the
#: paper's non-homogeneous exponents leave a band about 100 times wider (test_observers)
OBSERVER_TAIL = 1e-4

#: relative: two closed-loop RMSEs that the model says are the same (a fully modelled elastomer
#: against the nominal plant) agree to a few percent; the unmodelled case is off by > 10x
CLOSED_LOOP_REL = 0.05

# --- timing ----------------------------------------------------------------------------------

#: s: link timeout and board watchdog of the pseudo-terminal (pty) emulator tests, widened from
#: the shipped 0.1 s so that a loaded 2-core test machine (emulator thread, loop, other test
#: processes) does not trip them while the fault under test is what must trip
PTY_LINK_SLACK_S = 0.5

#: relative: wall-clock measurements of a paced 200 Hz loop (mean tick interval, host against board
#: duration) on a shared test machine; the scheduler's jitter averages out to a few percent over 100+ ticks
TIMING_REL = 0.05
