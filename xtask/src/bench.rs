//! `cargo xtask bench`: every benchmark, then one table (component, figure, median, p99).
//!
//! Criterion's results are read from `<target>/criterion/*/*/new/` (the median from
//! `estimates.json`, the 99th percentile of the per-iteration times in `sample.json`); benches
//! that measure on their own print `NAME: median X UNIT, p99 Y UNIT…` lines, which are taken
//! from their output.

use std::path::Path;

use anyhow::Context;

/// One row of the table.
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct Row {
    pub component: String,
    pub figure: String,
    pub median: String,
    pub p99: String,
}

/// A duration in nanoseconds, in the unit that reads best.
pub(crate) fn human(nanoseconds: f64) -> String {
    match nanoseconds {
        n if n >= 1e9 => format!("{:.2} s", n / 1e9),
        n if n >= 1e6 => format!("{:.1} ms", n / 1e6),
        n if n >= 1e3 => format!("{:.1} µs", n / 1e3),
        n => format!("{n:.0} ns"),
    }
}

/// The `q` quantile (0–1) of `values`, nearest rank.
pub(crate) fn quantile(values: &mut [f64], q: f64) -> Option<f64> {
    if values.is_empty() {
        return None;
    }
    values.sort_by(f64::total_cmp);
    let rank = ((q * values.len() as f64).ceil() as usize).clamp(1, values.len());
    Some(values[rank - 1])
}

/// Rows from criterion's result folders under `criterion`.
pub(crate) fn criterion_rows(criterion: &Path) -> anyhow::Result<Vec<Row>> {
    let mut rows = Vec::new();
    let Ok(groups) = std::fs::read_dir(criterion) else { return Ok(rows) };
    // `<group>/<bench>/new` for grouped benches, `<bench>/new` for single ones.
    let mut folders: Vec<_> = groups
        .flatten()
        .flat_map(|group| {
            let nested = std::fs::read_dir(group.path()).into_iter().flatten().flatten().map(|bench| bench.path());
            std::iter::once(group.path()).chain(nested).collect::<Vec<_>>()
        })
        .map(|bench| bench.join("new"))
        .filter(|new| new.join("benchmark.json").is_file())
        .collect();
    folders.sort();
    for new in folders {
        let read = |name: &str| -> anyhow::Result<serde_json::Value> {
            let path = new.join(name);
            serde_json::from_str(
                &std::fs::read_to_string(&path).with_context(|| format!("cannot read {}", path.display()))?,
            )
            .with_context(|| format!("{} is not JSON", path.display()))
        };
        let (benchmark, estimates, sample) = (read("benchmark.json")?, read("estimates.json")?, read("sample.json")?);
        let median = estimates["median"]["point_estimate"].as_f64().unwrap_or(f64::NAN);
        let mut per_iteration: Vec<f64> = sample["times"]
            .as_array()
            .into_iter()
            .flatten()
            .zip(sample["iters"].as_array().into_iter().flatten())
            .filter_map(|(time, iters)| Some(time.as_f64()? / iters.as_f64()?.max(1.0)))
            .collect();
        let figure: Vec<&str> =
            [&benchmark["function_id"], &benchmark["value_str"]].into_iter().filter_map(|part| part.as_str()).collect();
        rows.push(Row {
            component: benchmark["group_id"].as_str().unwrap_or_default().to_owned(),
            figure: if figure.is_empty() { "—".into() } else { figure.join(", ") },
            median: human(median),
            p99: quantile(&mut per_iteration, 0.99).map_or_else(|| "—".into(), human),
        });
    }
    Ok(rows)
}

/// `component/figure: median 14.3 µs, p99 104.4 µs, …` → a row.
pub(crate) fn printed_row(line: &str) -> Option<Row> {
    let (name, rest) = line.split_once(": median ")?;
    let (component, figure) = name.split_once('/')?;
    let (median, rest) = rest.split_once(", p99 ")?;
    let p99 = rest.split(',').next()?;
    (!component.contains(' ')).then(|| Row {
        component: component.to_owned(),
        figure: figure.to_owned(),
        median: median.trim().to_owned(),
        p99: p99.trim().to_owned(),
    })
}

/// The benches' output of the last run, kept in the target folder for `--table`.
pub(crate) const PRINTED: &str = "bench-output.txt";

/// The table of the last run in `target`: criterion's results and the figures the benches printed.
pub(crate) fn table(target: &Path) -> anyhow::Result<String> {
    let mut rows = criterion_rows(&target.join("criterion"))?;
    let printed = std::fs::read_to_string(target.join(PRINTED)).unwrap_or_default();
    rows.extend(printed.lines().filter_map(printed_row));
    Ok(render(&rows))
}

/// The table as Markdown.
pub(crate) fn render(rows: &[Row]) -> String {
    let mut text = String::from("| component | figure | median | p99 |\n|---|---|---|---|\n");
    for row in rows {
        text.push_str(&format!("| {} | {} | {} | {} |\n", row.component, row.figure, row.median, row.p99));
    }
    text
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reads_printed_figures_and_renders_units() {
        let row =
            printed_row("interlock/reading_to_stop_call: median 14.3 µs, p99 104.4 µs, max 523.6 µs over 500").unwrap();
        assert_eq!(
            (row.component.as_str(), row.figure.as_str(), row.median.as_str(), row.p99.as_str()),
            ("interlock", "reading_to_stop_call", "14.3 µs", "104.4 µs")
        );
        assert_eq!(printed_row("Benchmarking stt/short: Analyzing"), None);
        assert_eq!(human(1_354_193_530.0), "1.35 s");
        assert_eq!(human(27_400_000.0), "27.4 ms");
        assert_eq!(quantile(&mut [3.0, 1.0, 2.0], 0.99), Some(3.0));
        assert_eq!(quantile(&mut (1..=100).map(f64::from).collect::<Vec<_>>(), 0.99), Some(99.0));
    }
}
