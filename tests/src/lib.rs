//! End-to-end tests of the pipeline live in `tests/tests/`; this library
//! holds the helpers they share. It depends on everything and nothing
//! depends on it.
