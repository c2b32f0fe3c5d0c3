//! Compile-fail proofs that only the policy gate makes an `AuthorizedMotion`.

#[test]
fn authorized_motion_cannot_be_built_or_deserialised_outside_the_gate() {
    let cases = trybuild::TestCases::new();
    cases.compile_fail("tests/compile_fail/*.rs");
}
