"""Generated code (mavgen); do not edit. Regenerate with ``python -m rotorlink.gen_dialect``."""
