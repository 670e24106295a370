"""The former home of the staggered stepper and the step control: the stepper is
:mod:`fipy_rafts.staggered`, the step control :mod:`fipy_rafts.step_control`.  Importing from here keeps
working."""
from .staggered import QUASI_STATIC_RATIO, STALL_SWEEPS, StaggeredStepper  # noqa: F401
from .step_control import (ERROR_NORMS, TIME_SCHEMES, StepController, StepFailure, StepInfo,  # noqa: F401
                           StepOutcome, StepStop)

__all__ = ["StaggeredStepper", "StepFailure", "StepStop", "StepController", "StepInfo", "StepOutcome",
           "ERROR_NORMS", "TIME_SCHEMES"]
