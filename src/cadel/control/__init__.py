"""Controller design for cadel: specifications, PID, internal-model servo, LQR, 2-DOF terms.

Every design compiles into one runtime form, :class:`LinearController` (see
:mod:`cadel.control.base`), which the simulator and the hardware loop run unchanged.

The names of :data:`__all__` are imported from their submodule on first use (PEP 562),
so ``import cadel.control`` -- and every ``from cadel.control.<module> import ...``,
which imports this package first -- does not load python-control, SciPy and
matplotlib for modules that do not need them.

>>> from cadel.control import LinearController, design_pid_frequency
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from cadel._lazy import lazy_exports

#: public name -> the submodule of :mod:`cadel.control` that defines it
_EXPORTS: dict[str, str] = {
    # cadel.control.analysis
    "ClosedLoop": "analysis",
    "DesignAnalysis": "analysis",
    "Margins": "analysis",
    "StepMetrics": "analysis",
    "analyse": "analysis",
    "closed_loop": "analysis",
    "design_table": "analysis",
    "loop_transfer": "analysis",
    "margins": "analysis",
    "step_metrics": "analysis",
    "step_response": "analysis",
    # cadel.control.base
    "W_LAYOUT": "base",
    "Controller": "base",
    "LinearController": "base",
    "Measurement": "base",
    "Reference": "base",
    "discretize": "base",
    # cadel.control.factory
    "METHODS": "factory",
    "DesignedController": "factory",
    "design_controller": "factory",
    "validate_controller_spec": "factory",
    # cadel.control.feedforward
    "Feedforward": "feedforward",
    "feedforward_row": "feedforward",
    "gravity_compensation_row": "feedforward",
    "model_inversion_row": "feedforward",
    # cadel.control.observer
    "DerivativeEstimator": "observer",
    "LuenbergerObserver": "observer",
    "derivative_estimator": "observer",
    "luenberger_observer": "observer",
    "observer_poles": "observer",
    # cadel.control.pid
    "THESIS_PID": "pid",
    "DerivativeFilter": "pid",
    "PidFrequencyDesign": "pid",
    "PidGains": "pid",
    "PidPolynomialDesign": "pid",
    "default_anti_windup_gain": "pid",
    "design_pid_frequency": "pid",
    "design_pid_polynomial": "pid",
    "pid_polynomial_poles": "pid",
    # cadel.control.poles
    "THESIS_EIGENVALUES": "poles",
    "explicit_poles": "poles",
    "poles_from_specs": "poles",
    "standard_polynomial_poles": "poles",
    # cadel.control.realize
    "pid_controller": "realize",
    "servo_anti_windup_gain": "realize",
    "servo_controller": "realize",
    # cadel.control.error_space
    "ErrorSpaceSystem": "error_space",
    "Exosystem": "error_space",
    "InternalModel": "error_space",
    "check_error_space_reachability": "error_space",
    "constant_exosystem": "error_space",
    "constant_plus_sine_exosystem": "error_space",
    "error_space_system": "error_space",
    "exosystem_from_name": "error_space",
    "internal_model": "error_space",
    "invariant_zeros": "error_space",
    "polynomial_exosystem": "error_space",
    "ramp_exosystem": "error_space",
    "sine_exosystem": "error_space",
    # cadel.control.specs
    "SecondOrderSpec": "specs",
    "Specs": "specs",
    "damping_from_overshoot": "specs",
    "second_order_spec": "specs",
    # cadel.control.statefeedback
    "THESIS_LQR": "statefeedback",
    "DesignWarning": "statefeedback",
    "LqrDesign": "statefeedback",
    "LqrWeights": "statefeedback",
    "PolePlacement": "statefeedback",
    "ServoDesign": "statefeedback",
    "acker": "statefeedback",
    "bryson_weights": "statefeedback",
    "design_lqr": "statefeedback",
    "design_servo_lqr": "statefeedback",
    "design_servo_poles": "statefeedback",
    "place_poles": "statefeedback",
}

__all__ = [
    "METHODS",
    "THESIS_EIGENVALUES",
    "THESIS_LQR",
    "THESIS_PID",
    "W_LAYOUT",
    "ClosedLoop",
    "Controller",
    "DerivativeEstimator",
    "DerivativeFilter",
    "DesignAnalysis",
    "DesignWarning",
    "DesignedController",
    "ErrorSpaceSystem",
    "Exosystem",
    "Feedforward",
    "InternalModel",
    "LinearController",
    "LqrDesign",
    "LqrWeights",
    "LuenbergerObserver",
    "Margins",
    "Measurement",
    "PidFrequencyDesign",
    "PidGains",
    "PidPolynomialDesign",
    "PolePlacement",
    "Reference",
    "SecondOrderSpec",
    "ServoDesign",
    "Specs",
    "StepMetrics",
    "acker",
    "analyse",
    "bryson_weights",
    "check_error_space_reachability",
    "closed_loop",
    "constant_exosystem",
    "constant_plus_sine_exosystem",
    "damping_from_overshoot",
    "default_anti_windup_gain",
    "derivative_estimator",
    "design_controller",
    "design_lqr",
    "design_pid_frequency",
    "design_pid_polynomial",
    "design_servo_lqr",
    "design_servo_poles",
    "design_table",
    "discretize",
    "error_space_system",
    "exosystem_from_name",
    "explicit_poles",
    "feedforward_row",
    "gravity_compensation_row",
    "internal_model",
    "invariant_zeros",
    "loop_transfer",
    "luenberger_observer",
    "margins",
    "model_inversion_row",
    "observer_poles",
    "pid_controller",
    "pid_polynomial_poles",
    "place_poles",
    "poles_from_specs",
    "polynomial_exosystem",
    "ramp_exosystem",
    "second_order_spec",
    "servo_anti_windup_gain",
    "servo_controller",
    "sine_exosystem",
    "standard_polynomial_poles",
    "step_metrics",
    "step_response",
    "validate_controller_spec",
]

if TYPE_CHECKING:
    from cadel.control.analysis import (
        ClosedLoop,
        DesignAnalysis,
        Margins,
        StepMetrics,
        analyse,
        closed_loop,
        design_table,
        loop_transfer,
        margins,
        step_metrics,
        step_response,
    )
    from cadel.control.base import (
        W_LAYOUT,
        Controller,
        LinearController,
        Measurement,
        Reference,
        discretize,
    )
    from cadel.control.error_space import (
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
    from cadel.control.factory import (
        METHODS,
        DesignedController,
        design_controller,
        validate_controller_spec,
    )
    from cadel.control.feedforward import (
        Feedforward,
        feedforward_row,
        gravity_compensation_row,
        model_inversion_row,
    )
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
    from cadel.control.poles import (
        THESIS_EIGENVALUES,
        explicit_poles,
        poles_from_specs,
        standard_polynomial_poles,
    )
    from cadel.control.realize import (
        pid_controller,
        servo_anti_windup_gain,
        servo_controller,
    )
    from cadel.control.specs import (
        SecondOrderSpec,
        Specs,
        damping_from_overshoot,
        second_order_spec,
    )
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


__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS, __all__)
