"""The whole cabin in lock-step: every core, no Zenoh, no wall clock (``minisim cosim``)."""
