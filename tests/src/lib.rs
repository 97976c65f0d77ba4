//! hrl-e2e: end-to-end tests across real processes (actors, replay, learner, orchestrator).
//! The tests themselves live in `tests/tests/`; unit tests live beside their code.
//!
//! No end-to-end test exists yet: they arrive with the data-plane issue (issue 5).
