"""hwp_env."""
