"""Pure diagnosis core: lock-in, sensitivities, scores, common mode, decision.

No sockets, clocks or files in this package. The service keeps its measuring
interval's samples (``companion.session.BufferedAccumulator``) and calls
:func:`analyse_session` once at the end; the campaign calls it on arrays.
:class:`SessionAccumulator` is the streaming form of the same estimator
(bounded memory, features at any time), the service's option
``CoreDiagnosis(streaming=True)``. :func:`decide` turns the resulting
:class:`SessionFeatures` and the vehicle's :class:`Baseline` into a
:class:`DiagnosisResult`.
"""

from companion.diagnosis.baseline import Baseline, session_statistics
from companion.diagnosis.config import DiagnosisConfig, null_space_pattern, quad_x_mixer
from companion.diagnosis.decision import decide
from companion.diagnosis.features import (
    SessionAccumulator,
    SessionFeatures,
    analyse_session,
    analyse_sessions,
)
from companion.diagnosis.plan import (
    ExcitationPlan,
    PlanRefusal,
    plan_excitation,
    plan_for_session,
)
from companion.diagnosis.result import DiagnosisResult, Verdict
from companion.errors import BaselineError

__all__ = [
    "Baseline",
    "BaselineError",
    "DiagnosisConfig",
    "DiagnosisResult",
    "ExcitationPlan",
    "PlanRefusal",
    "SessionAccumulator",
    "SessionFeatures",
    "Verdict",
    "analyse_session",
    "analyse_sessions",
    "decide",
    "null_space_pattern",
    "plan_excitation",
    "plan_for_session",
    "quad_x_mixer",
    "session_statistics",
]
