//! `botronka soak [--minutes N] [--seed S]`: the simulator for N minutes of real time in a world
//! that keeps changing, with a random fault every minute, measured from inside the process.
//!
//! ```text
//!  world(seed) ──▶ a scenario: each minute someone comes, talks, drives, meets an obstacle and
//!                  leaves, and one child crashes (or, a third of the time, a beating loop
//!                  hangs); each fault expects that child restarted within its bound (the first
//!                  restart's backoff plus RECOVERY_MARGIN; a hang adds the heartbeat's deadline)
//!  sim::run ──────▶ the expectations (faults recovered, never into an obstacle)
//!  sampler, every SAMPLE_PERIOD ──▶ resident memory, live tokio tasks, threads
//!  probe, every PROBE_PERIOD ─────▶ how late a timer tick fires (what the motion loop's ticks see)
//! ```
//!
//! It passes when every expectation holds and the live tasks stay within [`TASK_SLACK`] of the
//! first minute's most: a task that leaks with each turn or fault grows the count for ever. Memory
//! and lateness are figures to read, not thresholds: they depend on the machine.

use std::fmt::Write as _;
use std::sync::Arc;
use std::time::Duration;

use anyhow::Context;
use botronka_bus::{CHILDREN, Child, Source};
use botronka_hal::sim::{Scenario, WorldChange};
use tokio_util::sync::CancellationToken;

use crate::settings::Settings;
use crate::sim::{self, SimReport};

/// How often the process is sampled.
pub const SAMPLE_PERIOD: Duration = Duration::from_secs(10);
/// The lateness probe's period: the motion loop's own tick.
pub const PROBE_PERIOD: Duration = Duration::from_millis(50);
/// How many more live tasks than in the first minute still count as no leak (turns in flight).
pub const TASK_SLACK: usize = 8;
/// What a crashed child gets on top of its first restart's backoff to be back, on a busy machine.
pub const RECOVERY_MARGIN: Duration = Duration::from_secs(3);

/// One look at the process.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Sample {
    /// Time since the sampler started, at the start of the soak.
    pub at: Duration,
    /// Resident memory (`VmRSS`) in kB; 0 when `/proc/self/status` cannot be read.
    pub resident_kb: u64,
    /// Live tokio tasks on the runtime: the figure a leak shows in.
    pub tasks: usize,
    /// OS threads of the process (`Threads`); 0 when `/proc/self/status` cannot be read.
    pub threads: u64,
}

/// What a soak measured.
#[derive(Debug)]
pub struct SoakReport {
    /// Length asked for (`--minutes`), in minutes of real time; the generated scenario lasts 5 s more.
    pub minutes: u32,
    /// Seed of the generated world and its faults (`--seed`): the same seed, the same scenario.
    pub seed: u64,
    /// The simulator's report on the generated scenario, its expectations included.
    pub sim: SimReport,
    /// Crashes and hangs scheduled in the scenario, one a minute.
    pub faults: usize,
    /// The process sampled every [`SAMPLE_PERIOD`], in time order.
    pub samples: Vec<Sample>,
    /// Each probe tick's lateness, sorted.
    pub lateness: Vec<Duration>,
}

impl SoakReport {
    /// The first minute's most live tasks (the baseline), and the most seen after it.
    fn task_growth(&self) -> Option<(usize, usize)> {
        let first_minute = |sample: &&Sample| sample.at <= Duration::from_secs(60);
        let baseline = self.samples.iter().filter(first_minute).map(|sample| sample.tasks).max()?;
        let later = self.samples.iter().filter(|sample| !first_minute(sample)).map(|sample| sample.tasks).max();
        Some((baseline, later.unwrap_or(baseline)))
    }

    /// Every expectation held, no critical child escalated, and the live tasks stayed within [`TASK_SLACK`]
    /// of the first minute's most.
    pub fn passed(&self) -> bool {
        self.sim.passed() && self.task_growth().is_none_or(|(baseline, most)| most <= baseline + TASK_SLACK)
    }

    fn percentile(&self, fraction: f64) -> Duration {
        let at = ((self.lateness.len() as f64 - 1.0) * fraction).round() as usize;
        self.lateness.get(at).copied().unwrap_or_default()
    }

    /// The simulator's summary, then memory growth, live tasks, threads, tick lateness and the verdict, for stdout.
    pub fn render(&self) -> String {
        let mut out = self.sim.render();
        let _ = writeln!(out, "soak: {} min, seed {}, {} faults injected", self.minutes, self.seed, self.faults);
        if let (Some(first), Some(last)) =
            (self.samples.iter().find(|s| s.at >= Duration::from_secs(60)), self.samples.last())
        {
            let grown = last.resident_kb as f64 - first.resident_kb as f64;
            let minutes = (last.at.saturating_sub(first.at)).as_secs_f64() / 60.0;
            let _ = writeln!(
                out,
                "  resident memory: {:.1} MB after the first minute, {:.1} MB at the end ({:+.2} MB/min)",
                first.resident_kb as f64 / 1024.0,
                last.resident_kb as f64 / 1024.0,
                if minutes > 0.0 { grown / 1024.0 / minutes } else { 0.0 },
            );
        }
        let per_minute: Vec<String> = self
            .samples
            .iter()
            .filter(|sample| sample.at.as_secs() % 60 < SAMPLE_PERIOD.as_secs())
            .map(|sample| format!("{:.1}", sample.resident_kb as f64 / 1024.0))
            .collect();
        let _ = writeln!(out, "  resident memory at each minute (MB): {}", per_minute.join(" "));
        if let Some((baseline, most)) = self.task_growth() {
            let verdict = if most <= baseline + TASK_SLACK { "no leak" } else { "GROWING" };
            let _ = writeln!(out, "  live tasks: at most {baseline} in the first minute, {most} after it ({verdict})");
        }
        if let Some(threads) = self.samples.iter().map(|sample| sample.threads).max() {
            let _ = writeln!(out, "  threads: at most {threads}");
        }
        let _ = writeln!(
            out,
            "  tick lateness ({} ticks of {} ms): p50 {:.2} ms, p99 {:.2} ms, max {:.2} ms",
            self.lateness.len(),
            PROBE_PERIOD.as_millis(),
            self.percentile(0.5).as_secs_f64() * 1e3,
            self.percentile(0.99).as_secs_f64() * 1e3,
            self.lateness.last().copied().unwrap_or_default().as_secs_f64() * 1e3,
        );
        let _ = writeln!(out, "soak {}", if self.passed() { "passed" } else { "FAILED" });
        out
    }
}

/// SplitMix64: a seeded, reproducible world without a dependency.
struct Dice(u64);

impl Dice {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    fn below(&mut self, n: u64) -> u64 {
        self.next() % n
    }

    fn pick<'a, T>(&mut self, items: &'a [T]) -> &'a T {
        &items[self.below(items.len() as u64) as usize]
    }
}

const PEOPLE: [&str; 3] = ["olek", "anna", "stranger"];
const TRUSTS: [&str; 4] = ["owner", "friend", "guest", "unknown"];
const SAYINGS: [&str; 10] = [
    "hello",
    "what time is it",
    "what is your name",
    "please turn left",
    "move forward for two seconds",
    "stop",
    "follow me",
    "how are you",
    "go back for one second",
    "thank you",
];
const COMMANDS: [&str; 4] = ["move forward for three seconds", "turn right", "go back for one second", "stop"];

/// The scenario of a soak: `minutes` of the world cycle below, one crash a minute.
pub fn scenario(minutes: u32, seed: u64, settings: &Settings) -> String {
    let mut dice = Dice(seed);
    let first_restart = settings.supervisor.backoff_initial_s.duration();
    let crash_bound = first_restart + RECOVERY_MARGIN;
    // A hang is seen when the heartbeat has been silent past its deadline, at the next look.
    let hung_after = settings.supervisor.hung_after();
    let hang_bound = hung_after + hung_after / 4 + crash_bound;
    let mut text = String::new();
    let _ = writeln!(text, "# A soak of {minutes} min (seed {seed}): one fault a minute.");
    let _ = writeln!(text, "duration {} s", u64::from(minutes) * 60 + 5);
    let _ = writeln!(text, "known \"olek\" as owner\nknown \"anna\" as friend");
    let mut expectations = vec!["expect never: distance below 18 cm".to_owned()];
    for minute in 0..u64::from(minutes) {
        let at = |seconds: u64| (minute * 60 + seconds) * 1000;
        let person = dice.pick(&PEOPLE);
        let _ = writeln!(text, "at {} ms: person \"{person}\" appears", at(1));
        let _ = writeln!(text, "at {} ms: says \"{}\"", at(4), dice.pick(&SAYINGS));
        // An obstacle may come closer, but not nearer than 30 cm before it is cleared: only the
        // robot's own driving could take a reading below the interlock's limit.
        let distance = 60 + dice.below(140);
        let closing = dice.below((distance - 30) / 11 + 1);
        let _ = writeln!(text, "at {} ms: obstacle at {distance} cm closing at {closing} cm/s", at(9));
        let _ = writeln!(text, "at {} ms: command \"{}\" as {}", at(10), dice.pick(&COMMANDS), dice.pick(&TRUSTS));
        let _ = writeln!(text, "at {} ms: says \"{}\"", at(16), dice.pick(&SAYINGS));
        let _ = writeln!(text, "at {} ms: obstacle cleared", at(20));
        // The fault may land while the robot drives (from 10 s) or not; a third are hangs.
        let fault_at = at(11) + dice.below(34_000);
        let (fault, child, bound) = if dice.below(3) == 0 {
            // Only the children that beat a heartbeat are caught when they hang.
            let beating: Vec<Source> = CHILDREN.iter().filter(|child| child.beats).map(|child| child.source).collect();
            ("hang", *dice.pick(&beating), hang_bound)
        } else {
            let children: Vec<Source> = Child::always_started().collect();
            ("crash", *dice.pick(&children), crash_bound)
        };
        let _ = writeln!(text, "at {fault_at} ms: {fault} {child}");
        expectations.push(format!(
            "expect from {fault_at} ms by {} ms: actor {child} restarted",
            fault_at + bound.as_millis() as u64
        ));
        let _ = writeln!(text, "at {} ms: command \"{}\" as {}", at(48), dice.pick(&COMMANDS), dice.pick(&TRUSTS));
        let _ = writeln!(text, "at {} ms: person \"{person}\" leaves", at(52));
    }
    text.push_str(&expectations.join("\n"));
    text.push('\n');
    text
}

/// Runs the soak: the simulator on `scenario(minutes, seed)` with the sampler and the probe beside it.
pub async fn soak(
    settings: Arc<Settings>,
    minutes: u32,
    seed: u64,
    interrupt: CancellationToken,
) -> anyhow::Result<SoakReport> {
    let text = scenario(minutes, seed, &settings);
    let scenario = Scenario::parse("soak", &text).context("the generated soak scenario")?;
    let faults = scenario.timeline.iter().filter(|step| is_fault(&step.change)).count();
    let stop = CancellationToken::new();
    let sampler = tokio::spawn(sample_every(SAMPLE_PERIOD, stop.clone()));
    let probe = tokio::spawn(probe_lateness(PROBE_PERIOD, stop.clone()));
    let sim = sim::run(settings, &scenario, None, interrupt).await;
    stop.cancel();
    let samples = sampler.await.context("the sampler")?;
    let mut lateness = probe.await.context("the lateness probe")?;
    lateness.sort_unstable();
    Ok(SoakReport { minutes, seed, sim: sim?, faults, samples, lateness })
}

fn is_fault(change: &WorldChange) -> bool {
    matches!(change, WorldChange::Crash { .. } | WorldChange::Hang { .. })
}

async fn sample_every(period: Duration, stop: CancellationToken) -> Vec<Sample> {
    let started = tokio::time::Instant::now();
    let mut tick = tokio::time::interval(period);
    let mut samples = Vec::new();
    loop {
        tokio::select! {
            () = stop.cancelled() => break,
            _ = tick.tick() => {
                let (resident_kb, threads) = process_status();
                let tasks = tokio::runtime::Handle::current().metrics().num_alive_tasks();
                samples.push(Sample { at: started.elapsed(), resident_kb, tasks, threads });
            }
        }
    }
    samples
}

/// Resident memory (kB) and threads of this process, from `/proc/self/status` (0 where unreadable).
fn process_status() -> (u64, u64) {
    let status = std::fs::read_to_string("/proc/self/status").unwrap_or_default();
    let field = |name: &str| {
        status
            .lines()
            .find_map(|line| line.strip_prefix(name))
            .and_then(|rest| rest.split_whitespace().next())
            .and_then(|value| value.parse().ok())
            .unwrap_or(0)
    };
    (field("VmRSS:"), field("Threads:"))
}

async fn probe_lateness(period: Duration, stop: CancellationToken) -> Vec<Duration> {
    let mut tick = tokio::time::interval(period);
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    let mut lateness = Vec::new();
    loop {
        tokio::select! {
            () = stop.cancelled() => break,
            scheduled = tick.tick() => lateness.push(scheduled.elapsed()),
        }
    }
    lateness
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_soak_world_is_reproducible_and_breaks_one_child_a_minute() {
        let settings =
            crate::settings::load(None, &crate::settings::Environ::default()).expect("defaults load").settings;
        let text = scenario(3, 11, &settings);
        assert_eq!(text, scenario(3, 11, &settings), "the same seed, the same world");
        assert_ne!(text, scenario(3, 12, &settings));
        let parsed = Scenario::parse("soak", &text).expect("parses");
        let faults: Vec<_> = parsed.timeline.iter().filter(|step| is_fault(&step.change)).map(|step| step.at).collect();
        assert_eq!(faults.len(), 3);
        let hangs = (0..40).filter(|seed| scenario(1, *seed, &settings).contains(": hang ")).count();
        assert!((5..=25).contains(&hangs), "about a third of the faults are hangs: {hangs} of 40");
        for (minute, at) in faults.iter().enumerate() {
            assert!(
                (Duration::from_secs(60 * minute as u64)..Duration::from_secs(60 * (minute as u64 + 1))).contains(at)
            );
        }
        assert_eq!(parsed.expectations.len(), 4, "a recovery per crash, and never into an obstacle");
    }
}
