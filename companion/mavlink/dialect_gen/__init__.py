"""Generated code (mavgen); do not edit. Regenerate with ``python -m companion.mavlink.gen_dialect``."""
