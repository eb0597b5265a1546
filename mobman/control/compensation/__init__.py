"""The adaptive dynamic compensation layer (paper §6.3, eq. 20 and 25).

- :mod:`.law`: :class:`DynamicCompensation`, eq. 20 and the projected update eq. 25, and the
  command envelope on ``v_ref``;
- :mod:`.parameter_set`: the box of physically consistent parameters the estimates are kept
  in, and the parameters' physical scales (the adaptation gain);
- :mod:`.steady`: the platform speed and turning rate the velocity servos hold at steady state
  under the command envelope.
"""

from mobman.control.compensation.law import (
    MODES,
    SATURATE,
    STEP_GAIN,
    CompensationGains,
    DynamicCompensation,
)
from mobman.control.compensation.parameter_set import PROJECTIONS, ParameterSet, parameter_box

__all__ = ["MODES", "PROJECTIONS", "SATURATE", "STEP_GAIN", "CompensationGains",
           "DynamicCompensation", "ParameterSet", "parameter_box"]
