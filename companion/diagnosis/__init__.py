"""Pure diagnosis core: lock-in, sensitivities, scores, common mode, decision.

No sockets, clocks or files in this package.
"""

from companion.diagnosis.result import DiagnosisResult, Verdict

__all__ = ["DiagnosisResult", "Verdict"]
