"""Reusable reliability tools for tests and benchmarks.

- :mod:`harness.relay`: :class:`~harness.relay.LossyRelay`, a seeded lossy UDP
  relay (loss, bursts, duplication, reordering, latency, jitter, cut/restore, rewrites).
- :mod:`harness.fuzz`: :class:`~harness.fuzz.MavFuzzer`, seeded MAVLink fuzz
  (garbage, broken frames, valid frames with absurd values) for either endpoint.
- :mod:`harness.flight`: the real emulator and the real companion CLI as subprocesses,
  wired through a relay, with a pymavlink ground station.
"""
