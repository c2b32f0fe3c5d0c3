//! the bus's integration tests, in one binary (one link).

mod authorized_motion;
mod bus_discipline;
mod state_rules;
