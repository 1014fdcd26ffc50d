"""The decision (docs/METHOD.md, "Decision rule"): features + baseline -> verdict.

Order of the rules (first that fires wins):

1. **Inconclusive** when the session cannot support a verdict: fewer than
   ``min_windows`` valid windows (the reason names the commonest rejection:
   excitation not seen, gaps, stopped rotor, not steady, and the measured
   per-ESC sample rate when it is below what the excitation needs),
   non-finite scores, a baseline made for another layout, or no statistic
   left to judge once the refused channels (constant, stuck or quantised
   current / power, :func:`~companion.diagnosis.features.channel_validity`)
   are taken out. A refused channel never names a rotor: its amplitudes
   are NaN, so every score made from it is missing, and the decision runs
   on the others (e.g. speed-only: mean-speed isolation and the lock-in
   CM); ``details["channels"]`` says which were used and
   ``details["statistics_used"]`` which statistics were judged. A pair
   needs both its rotors' channels; an isolation score needs every
   rotor's (against a subset of "the others" it would not be the statistic
   the baseline calibrated), so one dead current sensor leaves the other
   pair's score and the speed-only statistics.
2. **Localised** when a pairwise score's median leaves its band
   ``centre +- max(band_sigma * spread, pair_floor)``; its sign names the
   rotor (positive: the pair's first rotor). Both pairs out: two rotors.
3. **Localised** when a rotor of a pair whose score stayed inside its band
   has an isolation score that rises above its band: the lock-in
   isolation, and with ``use_steady_state`` the steady-state ``ln P/w^3``
   isolation (friction: more power at the same speed) and the mean-speed
   isolation (thrust loss: the rotor must spin faster than its peers to
   carry its share). This names faults that the two-pair plane cannot see,
   such as friction on both rotors of one diagonal pair, and, being a mean
   over the whole session rather than a 5 Hz amplitude, it keeps working at
   ESC-telemetry noise levels where the lock-in scores drown. Only a *rise*
   names a rotor: with two faulty rotors
   out of four, the median of "the others" of a healthy rotor contains a
   faulty one, which pushes its score *down*; and a weakened rotor's
   diagonal partner slows down (negative speed isolation).

   Both the lock-in sensitivity and the mean-speed isolation follow a
   rotor's operating point, so a payload that moves the centre of gravity
   shifts them alike: a baseline is valid for one payload configuration.
4. **Global** when the common-mode indicator ``dCM = CM / CM_ref - 1``
   (bus-voltage compensated if the baseline found that this helps) or, with
   ``use_steady_state``, the steady-state common mode leaves its band while
   the pairwise scores stay inside.
5. **Healthy** otherwise.

A fault-type hint is attached to localised rotors where the data supports
one: the steady-state ``ln P/w^3`` isolation rises with added friction
(more power at the same speed) and hardly moves with thrust loss, while a
thrust loss makes the rotor spin faster than its peers to carry its share
(``speed_iso``). Both above band: "mixed".
"""

from __future__ import annotations

import math
from typing import Any

from companion.diagnosis.baseline import Baseline, session_statistics, within_session_se
from companion.diagnosis.config import DiagnosisConfig
from companion.diagnosis.features import SessionFeatures
from companion.diagnosis.result import DiagnosisResult, Verdict

__all__ = ["decide"]


def _band(
    baseline: Baseline,
    key: str,
    floor: float,
    config: DiagnosisConfig,
    own_se: dict[str, float] | None = None,
) -> float:
    """``max(band_sigma * sigma, floor)``; NaN when the baseline has no spread.

    ``sigma`` is the healthy between-session spread, or this session's own
    standard error if that is larger: a short or lossy session (few valid
    windows) scatters more than the full sessions the baseline was made of,
    and must not be judged by their narrower band.
    """
    s = baseline.spread.get(key, math.nan)
    if not math.isfinite(s):
        return math.nan
    se = (own_se or {}).get(key, math.nan)
    if math.isfinite(se):
        s = max(s, se)
    return max(config.band_sigma * s, floor)


def _finite(x: float) -> float | None:
    return x if math.isfinite(x) else None


def _rate_reason(features: SessionFeatures, config: DiagnosisConfig) -> str | None:
    """The slowest ESC's rate, when it is below what the excitation needs (else None)."""
    rates = [(r, m + 1) for m, r in enumerate(features.esc_rate_hz) if math.isfinite(r)]
    f_e = config.excitation_freq_hz
    need = config.min_samples_per_period * f_e
    silent = [m + 1 for m, r in enumerate(features.esc_rate_hz) if not math.isfinite(r)]
    if silent and features.windows_total:
        return f"ESC {silent[0]} sent no telemetry"
    if not rates:
        return None
    rate, esc = min(rates)
    if rate < need:
        return (
            f"ESC {esc} telemetry at {rate:.3g} Hz: too slow for a {f_e:g} Hz excitation"
            f" (needs >= {need:g} Hz)"
        )
    return None


def decide(
    features: SessionFeatures, baseline: Baseline | None, config: DiagnosisConfig
) -> DiagnosisResult:
    """Verdict of one session. Never raises on bad data: inconclusive with a reason.

    Parameters
    ----------
    features
        The session's features (:func:`analyse_session` or
        :meth:`SessionAccumulator.features`).
    baseline
        The vehicle's healthy baseline; ``None`` uses :meth:`Baseline.default`
        (pairwise and isolation scores only, ``cm`` is ``None``).
    config
        Diagnosis configuration (bands, validity limits).

    Examples
    --------
    Rotor 3 draws 10 % more current per unit speed than its pair partner:

    >>> import numpy as np
    >>> from companion.diagnosis import DiagnosisConfig, analyse_session, decide
    >>> cfg = DiagnosisConfig()  # 5 Hz excitation, windows of 10 periods
    >>> t = np.arange(0.0, 6.0, 1 / 250)  # 6 s of ESC samples at 250 Hz
    >>> u = 0.5 + 0.02 * np.outer(np.sin(2 * np.pi * 5.0 * t), cfg.excitation_pattern)
    >>> rpm, volt = 4500 + 2000 * (u - 0.5), np.full_like(u, 15.8)
    >>> amps = 5 + np.array([20.0, 20.0, 22.0, 20.0]) * (u - 0.5)
    >>> f = analyse_session(t, rpm, volt, amps, t, u, cfg)
    >>> result = decide(f, None, cfg)  # never calibrated: Baseline.default
    >>> result.verdict.name, result.rotors, round(result.s34, 3)
    ('LOCALIZED', (3,), 0.095)
    """
    try:
        return _decide(features, baseline, config)
    except (ArithmeticError, ValueError, TypeError, KeyError, IndexError) as exc:
        # The boundary promise: unusable data gives a reason, never a traceback.
        return DiagnosisResult.inconclusive(f"unusable session data: {exc}")


def _decide(
    features: SessionFeatures, baseline: Baseline | None, config: DiagnosisConfig
) -> DiagnosisResult:
    n_used = features.windows_used
    if features.n_rotors != config.n_rotors or tuple(features.pairs) != tuple(config.pairs):
        return DiagnosisResult.inconclusive("session analysed with another rotor layout")
    if n_used < config.min_windows:
        why = max(features.invalid_reasons.items(), key=lambda kv: kv[1], default=None)
        if features.windows_total == 0:
            detail = "no telemetry in any window"
        elif why is not None:
            detail = f"most rejected windows: {why[0]}"
        else:
            detail = "session too short"
        rate = _rate_reason(features, config)
        stuck = [r for r in features.channel_reasons if " rpm " in r]
        head = "".join(f"{r}; " for r in ([rate] if rate else []) + stuck[:2])
        if rate is None and why is not None and "gap" in why[0] and features.esc_rate_hz:
            slow = min((r for r in features.esc_rate_hz if math.isfinite(r)), default=math.nan)
            if math.isfinite(slow):
                detail += (
                    f"; slowest ESC at {slow:.3g} Hz, holes over {config.max_gap_s:g} s"
                    f" in a {config.excitation_freq_hz:g} Hz excitation"
                )
        return DiagnosisResult.inconclusive(
            f"{head}only {n_used} valid lock-in window(s), need {config.min_windows} ({detail})",
            windows_used=n_used,
            details={
                "notes": list(features.notes),
                "esc_rate_hz": [_finite(r) for r in features.esc_rate_hz],
            },
        )
    base = baseline if baseline is not None else Baseline.default(config)
    if base.n_rotors != config.n_rotors or tuple(base.pairs) != tuple(config.pairs):
        return DiagnosisResult.inconclusive(
            "baseline was made for another rotor layout", windows_used=n_used
        )
    f_base = base.excitation_freq_hz
    if f_base is not None and not math.isclose(f_base, features.excitation_freq_hz, rel_tol=1e-6):
        # The responses depend on the frequency (the speed loop's and the
        # motor's dynamics): scores against another frequency's centres are
        # not healthy-calibrated.
        return DiagnosisResult.inconclusive(
            f"baseline made at {f_base:g} Hz, this session excited at"
            f" {features.excitation_freq_hz:g} Hz: recalibrate at the telemetry's rate",
            windows_used=n_used,
        )

    stats = session_statistics(features)
    own_se = within_session_se(features, config)
    pair_names = config.pair_names
    used = features.channels_used()
    refused_rotors = {
        r
        for r in range(1, config.n_rotors + 1)
        if r not in used["current"] or r not in used["power"]
    }
    s_vals = [stats[name] for name in pair_names]
    for (i, j), v in zip(config.pairs, s_vals, strict=True):
        # A pair whose channels were refused is not judged (its score is NaN
        # by construction); any other non-finite score is bad data.
        if not math.isfinite(v) and not {i, j} & refused_rotors:
            return DiagnosisResult.inconclusive(
                "pairwise scores are not finite", windows_used=n_used
            )
    s12 = s_vals[0] if s_vals else math.nan
    s34 = s_vals[1] if len(s_vals) > 1 else math.nan

    details: dict[str, Any] = {
        "baseline": base.source,
        "notes": list(features.notes),
        "channels": {k: list(v) for k, v in used.items()},
        "refused_channels": list(features.channel_reasons),
        "esc_rate_hz": [_finite(r) for r in features.esc_rate_hz],
    }
    judged: list[str] = []

    # --- pairwise scores --------------------------------------------------------
    named: set[int] = set()
    pair_dev: dict[str, float] = {}
    pair_band: dict[str, float] = {}
    for (i, j), name in zip(config.pairs, pair_names, strict=True):
        dev = stats[name] - base.centre.get(name, 0.0)
        band = _band(base, name, config.pair_floor, config, own_se)
        pair_dev[name], pair_band[name] = dev, band
        if math.isfinite(band) and math.isfinite(dev):
            judged.append(name)
        if math.isfinite(band) and abs(dev) > band:
            named.add(i if dev > 0 else j)
    details["pair_deviation"] = {k: _finite(v) for k, v in pair_dev.items()}
    details["pair_band"] = {k: _finite(v) for k, v in pair_band.items()}

    # --- per-rotor isolation (lock-in and steady state) --------------------------
    iso_dev: list[float | None] = []
    ss_dev: list[float | None] = []
    sp_dev: list[float | None] = []
    iso_named: set[int] = set()
    ss_over: set[int] = set()
    sp_over: set[int] = set()
    use_ss = config.use_steady_state
    for m in range(1, config.n_rotors + 1):
        for key, floor, devs, over, active in (
            (f"iso_{m}", config.isolation_floor, iso_dev, iso_named, True),
            (f"ss_iso_{m}", config.steady_floor, ss_dev, ss_over, use_ss),
            (f"speed_iso_{m}", config.speed_floor, sp_dev, sp_over, use_ss),
        ):
            if key not in base.centre or not math.isfinite(stats.get(key, math.nan)):
                devs.append(None)
                continue
            dev = stats[key] - base.centre[key]
            devs.append(dev)
            band = _band(base, key, floor, config, own_se)
            if active and math.isfinite(band):
                judged.append(key)
            if math.isfinite(band) and dev > band:
                over.add(m)
                if active:
                    iso_named.add(m)
    details["isolation_deviation"] = iso_dev
    details["steady_isolation_deviation"] = ss_dev
    details["speed_isolation_deviation"] = sp_dev

    # --- speed response per unit command (open-loop ESCs) -------------------------
    # Judged only where a refused current channel left no current/power score
    # (DiagnosisConfig.esc_mode). Two-sided: in the model friction and a
    # thrust-loss rotor's higher speed both lower the motor's |dw/dd|, but a
    # chipped blade that also loses drag torque unloads the motor and raises
    # it. A pair score cannot tell "i up" from "j down", so an out-of-band
    # pair names the one of its rotors whose own isolation moved most.
    duty = config.esc_mode == "duty"
    w_dev: dict[str, float | None] = {}
    w_out: dict[str, bool] = {}  # judged statistic -> out of its band
    w_keys = [(f"w{i}{j}", f"s{i}{j}", config.pair_floor) for i, j in config.pairs] + [
        (f"w_iso_{m}", f"iso_{m}", config.isolation_floor) for m in range(1, config.n_rotors + 1)
    ]
    for key, current_key, floor in w_keys:
        if key not in base.centre or not math.isfinite(stats.get(key, math.nan)):
            w_dev[key] = None
            continue
        dev = stats[key] - base.centre[key]
        w_dev[key] = dev
        if not duty or current_key in judged:
            continue
        band = _band(base, key, floor, config, own_se)
        if math.isfinite(band):
            w_out[key] = abs(dev) > band
    w_judged = list(w_out)
    w_named: set[int] = {m for m in range(1, config.n_rotors + 1) if w_out.get(f"w_iso_{m}", False)}
    for i, j in config.pairs:
        if w_out.get(f"w{i}{j}", False):
            iso_i = abs(w_dev.get(f"w_iso_{i}") or 0.0)
            iso_j = abs(w_dev.get(f"w_iso_{j}") or 0.0)
            w_named.add(i if iso_i >= iso_j else j)
    if sp_over and use_ss:
        # A thrust loss (the mean speeds say so) moves every rotor's operating
        # point, and the motor's speed response follows it: kT x 0.9 on rotor 3
        # moves w_iso_4 by -0.0054, noise-free (benchmarks/esc_mode_shifts.py).
        # The speed response then names nothing of its own.
        w_named = set()
    details["speed_response_deviation"] = {
        k: None if v is None else _finite(v) for k, v in w_dev.items()
    }
    details["speed_response_judged"] = w_judged
    judged.extend(w_judged)

    # --- common mode ---------------------------------------------------------------
    cm: float | None = None
    global_flags: list[str] = []
    if base.has_cm_reference and math.isfinite(stats["ln_cm"]):
        ln_v_ref = base.centre.get("ln_v", math.nan)
        comp = 0.0
        if base.cm_voltage_exponent and math.isfinite(ln_v_ref) and math.isfinite(stats["ln_v"]):
            comp = base.cm_voltage_exponent * (stats["ln_v"] - ln_v_ref)
        d_ln = stats["ln_cm"] - comp - base.centre["ln_cm"]
        cm = math.expm1(d_ln)
        details["cm_raw"] = math.expm1(stats["ln_cm"] - base.centre["ln_cm"])
        band = _band(base, "ln_cm", config.cm_floor, config)
        details["cm_band"] = _finite(math.expm1(band)) if math.isfinite(band) else None
        if math.isfinite(band):
            judged.append("ln_cm")
        if math.isfinite(band) and abs(d_ln) > band:
            global_flags.append("cm")
    if "steady_cm" in base.centre and math.isfinite(stats["steady_cm"]):
        ln_v_ref = base.centre.get("ln_v", math.nan)
        comp = 0.0
        if (
            base.steady_voltage_exponent
            and math.isfinite(ln_v_ref)
            and math.isfinite(stats["ln_v"])
        ):
            comp = base.steady_voltage_exponent * (stats["ln_v"] - ln_v_ref)
        d_ss = stats["steady_cm"] - comp - base.centre["steady_cm"]
        details["steady_cm"] = math.expm1(d_ss)
        band = _band(base, "steady_cm", config.steady_floor, config)
        details["steady_cm_band"] = _finite(math.expm1(band)) if math.isfinite(band) else None
        if use_ss and math.isfinite(band):
            judged.append("steady_cm")
        if use_ss and math.isfinite(band) and abs(d_ss) > band:
            global_flags.append("steady_cm")
    if "speed_cm" in base.centre and math.isfinite(stats["speed_cm"]):
        # Reported, not decided on: the hover speed level moves with mass and
        # air density as much as with a uniform thrust loss (docs/METHOD.md,
        # "Environment or degradation").
        details["speed_cm"] = math.expm1(stats["speed_cm"] - base.centre["speed_cm"])
    details["bus_voltage_v"] = _finite(features.mean_bus_voltage_v)
    if features.mean_temperature_c is not None:
        details["temperature_c"] = features.mean_temperature_c
    details["global_indicators"] = global_flags
    details["statistics_used"] = judged
    if not judged:
        # The power lines that only follow from a refused current add nothing.
        primary = [r for r in features.channel_reasons if "of the refused current" not in r]
        refused = "; ".join(primary[:4]) or "no statistic has a reference"
        if len(primary) > 4:
            refused += f"; and {len(primary) - 4} more"
        hint = (
            " (the speed channel alone has no reference in an uncalibrated baseline)"
            if base.source == "default"
            else ""
        )
        return DiagnosisResult.inconclusive(
            f"no usable channel left to judge: {refused}{hint}",
            windows_used=n_used,
            details=details,
        )

    # Isolation names rotors of the pairs whose score stayed inside its band
    # (a pair that is out has already named its rotor by the sign).
    out_pairs = {
        r
        for (i, j), name in zip(config.pairs, pair_names, strict=True)
        if math.isfinite(pair_band[name]) and abs(pair_dev[name]) > pair_band[name]
        for r in (i, j)
    }
    named |= {m for m in iso_named if m not in out_pairs}
    w_only = w_named - named
    named |= w_named
    # Reported as such: a verdict made without any current or power statistic.
    uses_current = any(
        k in pair_names or k.startswith(("iso_", "ss_iso_")) or k == "steady_cm" for k in judged
    )
    details["scores"] = "current and speed" if uses_current else "speed-only"
    if named:
        rotors = tuple(sorted(named))
        hints: dict[str, str] = {}
        for m in rotors:
            mech, aero = m in ss_over, m in sp_over
            hints[str(m)] = (
                "mixed"
                if mech and aero
                else "mechanical"
                if mech
                else "aerodynamic"
                if aero
                else "unknown"
            )
        details["fault_type"] = hints
        by_pair = {m for m in rotors if m in out_pairs}
        details["localised_by"] = {
            str(m): (
                "pairwise" if m in by_pair else "speed response" if m in w_only else "isolation"
            )
            for m in rotors
        }
        return DiagnosisResult(
            Verdict.LOCALIZED,
            rotors=rotors,
            details=details,
            s12=s12,
            s34=s34,
            cm=cm,
            windows_used=n_used,
        )
    if global_flags:
        rotors_all = tuple(range(1, config.n_rotors + 1))
        return DiagnosisResult(
            Verdict.GLOBAL,
            rotors=rotors_all,
            details=details,
            s12=s12,
            s34=s34,
            cm=cm,
            windows_used=n_used,
        )
    return DiagnosisResult(
        Verdict.HEALTHY, details=details, s12=s12, s34=s34, cm=cm, windows_used=n_used
    )
