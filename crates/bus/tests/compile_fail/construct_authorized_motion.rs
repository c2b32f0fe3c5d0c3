//! Nothing outside the policy gate can build an `AuthorizedMotion`: its fields are private.
use botronka_bus::motion::MotionPlan;
use botronka_bus::policy::AuthorizedMotion;

fn main() {
    let _forged = AuthorizedMotion { plan: MotionPlan::stop(), issued_at: tokio::time::Instant::now(), person: None, trust: botronka_bus::Trust::Owner, turn: None };
}
