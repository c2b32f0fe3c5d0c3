//! An `AuthorizedMotion` cannot come from JSON: nothing recorded, replayed or injected can drive the wheels.
use botronka_bus::policy::AuthorizedMotion;

fn main() {
    let _forged: AuthorizedMotion = serde_json::from_str("{}").unwrap();
}
