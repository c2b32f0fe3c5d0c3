//! Fast-path decision latency: one utterance through the rules and the gate.
#![allow(missing_docs, reason = "criterion_group! makes a public function without docs; a bench is no library")]

use botronka_bus::Trust;
use botronka_bus::policy::Requester;
use botronka_cognition::{AgentRules, ClockTime, decide};
use criterion::{BenchmarkId, Criterion, criterion_group, criterion_main};

fn fast_path(c: &mut Criterion) {
    let rules = AgentRules { policy: Default::default(), grammar: Default::default() };
    let friend = Requester::alone(Some("anna".into()), Trust::Friend);
    let clock = ClockTime { hour: 12, minute: 0 };
    let mut group = c.benchmark_group("fast_path/decide");
    for utterance in
        ["Hello, Botronka.", "Please move forward for two seconds.", "what time is it", "tell me about ladybugs"]
    {
        group.bench_with_input(BenchmarkId::from_parameter(utterance), utterance, |b, utterance| {
            b.iter(|| decide(utterance, &friend, &rules, clock, None));
        });
    }
    group.finish();
    // Hostile input stays linear: 10 kB of "go ahead and" (it once recursed), and 10 kB of words.
    let mut hostile = c.benchmark_group("fast_path/decide 10 kB");
    for (name, unit) in [("go ahead and", "go ahead and "), ("words", "please turn the lights on ")] {
        let text = unit.repeat(10_000 / unit.len());
        hostile.bench_with_input(BenchmarkId::from_parameter(name), &text, |b, text| {
            b.iter(|| decide(text, &friend, &rules, clock, None));
        });
    }
    hostile.finish();
}

criterion_group!(benches, fast_path);
criterion_main!(benches);
