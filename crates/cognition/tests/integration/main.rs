//! cognition's integration tests, in one binary (one link).

mod agent_actor;
mod llm_faults;
mod llm_server;
