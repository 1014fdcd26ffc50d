"""Integration tests against real autopilot SITLs (skipped when the SITL builds are absent)."""
