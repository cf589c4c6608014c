"""Gain tuning of the FREE rotation PID (thesis Sec. 3.2): root loci, step metrics, gain
search and a nonlinear closed-loop check.  Pure Python (python-control, numpy, matplotlib
with the Agg backend); no rclpy.  CLI: ``./free tune ...`` (see :func:`main`).

Linear model and handedness
---------------------------
The linearised rotation equation, Eq. (3.17) without the controller, is ::

    I_l phi'' + c_t phi' + k_t phi = -C2 P,      C2 = 2 pi R^3 cot(Gamma)   (Eq. 3.19)

with the *signed* winding angle Gamma (free_sim convention), so the plant gain
``b = -C2`` has the sign ``-sign(Gamma)``.  The controller works in the actuated
coordinate ``u = sigma * phi``, ``sigma = -sign(Gamma)`` (:mod:`free_control.rotation`), in
which the plant gain is ``b_u = sigma * b = |C2| > 0`` for either handedness.  The PID with
derivative on measurement, Eq. (3.1), ``P = Kp e + Ki int(e) - Kd u'``, then gives the
closed-loop characteristic polynomial (Eq. 3.21 multiplied by s) ::

    D(s) = I_l s^3 + (c_t + b_u Kd) s^2 + (k_t + b_u Kp) s + b_u Ki .

This is the thesis's Eq. (3.21) with ``C2 -> -b_u``: the thesis equations are literally
right only for C2 < 0, i.e. Gamma < 0 - which is what every MATLAB script of Appendix A
uses (Gamma = -40 deg for the PID/trajectory simulations, -20 deg in the root-locus
script) although the text says "Gamma = 40 deg".  Plugging C2(+40 deg) > 0 into the
printed equations gives a negative constant coefficient ``-C2 Ki`` (unstable for any
Ki > 0).  :func:`characteristic_polynomial` with ``literal_thesis=True`` reproduces that.

Eq. (3.25) forms ``1 + K num/den = 0`` for one gain K with the other two fixed
(Eqs. 3.22-3.24 generalised to a non-zero third gain):

=====  ===============  ==================================================
 K      num              den
=====  ===============  ==================================================
 Kp     b_u s            I s^3 + (c_t + b_u Kd) s^2 + k_t s + b_u Ki
 Ki     b_u              I s^3 + (c_t + b_u Kd) s^2 + (k_t + b_u Kp) s
 Kd     b_u s^2          I s^3 + c_t s^2 + (k_t + b_u Kp) s + b_u Ki
=====  ===============  ==================================================

(The printed Eq. 3.24 has ``-C2 s`` in the Kd numerator; the MATLAB script's
``num=[-c2 0 0]`` = ``-C2 s^2`` is the right one.  Eq. 3.21 also prints ``Kp - Kd s``.)

Closed loops (derivative on measurement): ``Y/Yd = b_u (Kp s + Ki) / D(s)`` and the
commanded pressure ``P/Yd = (Kp s + Ki)(I s^2 + c_t s + k_t) / D(s)``.

Gain search (:func:`search_gains`)
---------------------------------
Grid search over (Kp, Ki) (log-spaced) for each Kd in a list, followed by one local
refinement grid around the best point.  A candidate is *feasible* when, for a step of
``step`` rad from rest in the linear model: all closed-loop poles are in the open left
half-plane, the overshoot is <= ``overshoot_tol`` percent (default 0.1 %: "no
overshoot" up to numerical noise), and the commanded pressure stays within
``[0, p_max]`` (so the clamp of the real controller is never active and the linear
analysis holds).  The fastest feasible candidate - the smallest 2 % settling time, ties
broken by the rise time - wins.  Optionally (``control_period``; the CLI uses ``--dt``)
the *sampled* loop as the controller node runs it (:func:`sampled_closed_loop_poles`) must
be stable at that period, with the plant gain at phi = 0 and at the step target.  The
linear model has no regulator lag and one linearisation point, so the search also takes a
:class:`~free_control.tuning.robust.RangeRequirement` (the CLI always does): the sampled loop
with the regulator's lag and the sensor's sampling and latency, linearised at several
operating points over the experiment's range, stable with gain and phase margins at every
one (:mod:`free_control.tuning.robust`; the rotation gain grows ~4x towards the critical
pressure).  Check the result with :func:`verify_nonlinear` (``--check``, through the
regulator stand-in), through the real lockstep node graph (``./free tune --check-lockstep``,
added by ``free_bringup.experiment.tune``: simulator with regulator and IMU stand-ins + controller
processes) and on the rig.

Sampling matters: the Sec. 6.2 FREE has a lightly damped torsional mode
(``sqrt(k_t/I_l)`` ~ 250 rad/s, zeta ~ 0.06); with the thesis's gains the sampled loop is
stable only below a few ms of control period (:func:`max_stable_period`).
"""
from free_control.tuning.cli import build_parser, main, run
from free_control.tuning.discrete import max_stable_period, sampled_closed_loop_poles
from free_control.tuning.linear_step import TABLE_HEADER, StepAnalysis, analyze_step, step_info
from free_control.tuning.plant import (
    GAIN_NAMES,
    THESIS_GAINS,
    RotationPlant,
    characteristic_polynomial,
    closed_loop_poles,
    closed_loop_tf,
    controller_tf,
    plant_tf,
    pressure_tf,
    resolve_params,
    rotation_loop_for_gain,
    rotation_plant,
)
from free_control.tuning.plots import plot_linear_steps, plot_nonlinear, plot_root_locus
from free_control.tuning.robust import RangeRequirement, RangeResult, StandIns, check_range, stand_ins_for
from free_control.tuning.root_locus import RootLocus, break_points, default_gain_range, root_locus
from free_control.tuning.search import SearchResult, search_gains, target_gain_ratio
from free_control.tuning.verify import NL_HEADER, NonlinearResult, StepMetrics, verify_nonlinear

__all__ = [
    'GAIN_NAMES', 'THESIS_GAINS', 'RotationPlant', 'characteristic_polynomial', 'closed_loop_poles',
    'closed_loop_tf', 'controller_tf', 'plant_tf', 'pressure_tf', 'resolve_params', 'rotation_loop_for_gain',
    'rotation_plant', 'max_stable_period', 'sampled_closed_loop_poles', 'RootLocus', 'break_points',
    'default_gain_range', 'root_locus', 'TABLE_HEADER', 'StepAnalysis', 'analyze_step', 'step_info',
    'SearchResult', 'search_gains', 'target_gain_ratio', 'NL_HEADER', 'NonlinearResult', 'StepMetrics',
    'verify_nonlinear', 'RangeRequirement', 'RangeResult', 'StandIns', 'check_range', 'stand_ins_for',
    'plot_linear_steps', 'plot_nonlinear', 'plot_root_locus', 'build_parser', 'main', 'run',
]
