//! Holds the whole-cell integration tests in `tests/`; no code of its own.
