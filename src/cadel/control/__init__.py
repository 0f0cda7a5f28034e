"""Controller design for cadel: specifications, PID, internal-model servo, LQR, 2-DOF terms.

Every design compiles into one runtime form, :class:`LinearController` (see
:mod:`cadel.control.base`), which the simulator and the hardware loop run unchanged.
"""

from cadel.control.analysis import (
    ClosedLoop,
    DesignAnalysis,
    Margins,
    StepMetrics,
    analyse,
    bode_figure,
    closed_loop,
    design_table,
    loop_transfer,
    margins,
    step_figure,
    step_metrics,
    step_response,
)
from cadel.control.base import W_LAYOUT, Controller, LinearController, Measurement, Reference, discretize
from cadel.control.factory import METHODS, DesignedController, design_controller, validate_controller_spec
from cadel.control.feedforward import Feedforward, feedforward_row, gravity_compensation_row, model_inversion_row
from cadel.control.observer import (
    DerivativeEstimator,
    LuenbergerObserver,
    derivative_estimator,
    luenberger_observer,
    observer_poles,
)
from cadel.control.pid import (
    THESIS_PID,
    DerivativeFilter,
    PidFrequencyDesign,
    PidGains,
    PidPolynomialDesign,
    default_anti_windup_gain,
    design_pid_frequency,
    design_pid_polynomial,
    pid_polynomial_poles,
)
from cadel.control.poles import THESIS_EIGENVALUES, explicit_poles, poles_from_specs, standard_polynomial_poles
from cadel.control.realize import pid_controller, servo_anti_windup_gain, servo_controller
from cadel.control.servo import (
    ErrorSpaceSystem,
    Exosystem,
    InternalModel,
    check_error_space_reachability,
    constant_exosystem,
    constant_plus_sine_exosystem,
    error_space_system,
    exosystem_from_name,
    internal_model,
    invariant_zeros,
    polynomial_exosystem,
    ramp_exosystem,
    sine_exosystem,
)
from cadel.control.specs import SecondOrderSpec, Specs, damping_from_overshoot, second_order_spec
from cadel.control.statefeedback import (
    THESIS_LQR,
    DesignWarning,
    LqrDesign,
    LqrWeights,
    PolePlacement,
    ServoDesign,
    acker,
    bryson_weights,
    design_lqr,
    design_servo_lqr,
    design_servo_poles,
    place_poles,
)

__all__ = [name for name in dir() if not name.startswith("_")]
