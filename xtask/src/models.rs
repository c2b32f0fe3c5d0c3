//! `cargo xtask models [--from DIR] [--into DIR] [--base-url URL]`: the robot's models, fetched from
//! their upstream homes (or copied from DIR), checked, and kept in one folder.
//!
//! ```text
//!  each model: already in INTO and its sum matches? ─yes─▶ kept
//!              └─ no ─▶ --from DIR has it? ─▶ copy      ─┐
//!                       else (no --from) ─▶ curl upstream ─┴▶ temp file ─▶ sha256: pinned → must match,
//!                                                                         else trust on first download
//!                                                                         (recorded in INTO/SHA256SUMS) ─▶ rename
//! ```
//!
//! Pinned sums are the files whose upstream is the very file in `../shared/models` (its README
//! lists them); the rest are recorded the first time and checked every time after. `--base-url`
//! fetches every file from one place instead (a mirror; the tests serve `../shared/models` on
//! loopback). Model files are never looked for in package registries.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;

use anyhow::{Context, bail};

/// One model file of the robot.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Model {
    /// Its name in the models folder.
    pub file: &'static str,
    /// Its upstream home; `None`: only copied with `--from`.
    pub url: Option<&'static str>,
    /// Its sha256, where the upstream file is known.
    pub sha256: Option<&'static str>,
}

pub const MODELS: &[Model] = &[
    Model {
        file: "ggml-tiny.en.bin",
        url: Some("https://huggingface.co/ggerganov/whisper.cpp/resolve/main/ggml-tiny.en.bin"),
        sha256: None,
    },
    Model {
        file: "ggml-small.en.bin",
        url: Some("https://huggingface.co/ggerganov/whisper.cpp/resolve/main/ggml-small.en.bin"),
        sha256: None,
    },
    Model {
        file: "face_detection_yunet.onnx",
        url: Some(
            "https://github.com/opencv/opencv_zoo/raw/main/models/face_detection_yunet/face_detection_yunet_2023mar.onnx",
        ),
        sha256: Some("8f2383e4dd3cfbb4553ea8718107fc0423210dc964f9f4280604804ed2552fa4"),
    },
    Model {
        file: "face_recognition_sface_2021dec.onnx",
        url: Some(
            "https://github.com/opencv/opencv_zoo/raw/main/models/face_recognition_sface/face_recognition_sface_2021dec.onnx",
        ),
        sha256: None,
    },
    Model {
        file: "dlib_face_recognition_resnet_model_v1.onnx",
        url: None,
        sha256: Some("58c1b6b36f58e93406ecbb256b5ff92abe41300845f3905178fc5cd2cabf65a4"),
    },
    Model {
        file: "en_US-lessac-medium.onnx",
        url: Some(
            "https://huggingface.co/rhasspy/piper-voices/resolve/v1.0.0/en/en_US/lessac/medium/en_US-lessac-medium.onnx",
        ),
        sha256: None,
    },
    Model {
        file: "en_US-lessac-medium.onnx.json",
        url: Some(
            "https://huggingface.co/rhasspy/piper-voices/resolve/v1.0.0/en/en_US/lessac/medium/en_US-lessac-medium.onnx.json",
        ),
        sha256: None,
    },
    Model {
        file: "llm/qwen2.5-0.5b-instruct-q4_k_m.gguf",
        url: Some(
            "https://huggingface.co/Qwen/Qwen2.5-0.5B-Instruct-GGUF/resolve/main/qwen2.5-0.5b-instruct-q4_k_m.gguf",
        ),
        sha256: None,
    },
];

/// Where the files come from.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Origin {
    /// Their upstream homes, or every file from one base URL.
    Download { base_url: Option<String> },
    /// Copied from a folder; nothing is downloaded.
    Folder(PathBuf),
}

/// What happened to each model.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct Outcome {
    pub kept: Vec<&'static str>,
    pub fetched: Vec<&'static str>,
    pub missing: Vec<String>,
}

/// The sha256 of a file (coreutils' `sha256sum`).
fn sha256(path: &Path) -> anyhow::Result<String> {
    let out = Command::new("sha256sum").arg(path).output().context("cannot run sha256sum")?;
    anyhow::ensure!(out.status.success(), "sha256sum failed on {}", path.display());
    Ok(String::from_utf8_lossy(&out.stdout).split_whitespace().next().unwrap_or_default().to_owned())
}

/// `INTO/SHA256SUMS`: sums recorded at first download, as `sha256sum` writes them.
fn read_sums(into: &Path) -> BTreeMap<String, String> {
    std::fs::read_to_string(into.join("SHA256SUMS"))
        .unwrap_or_default()
        .lines()
        .filter_map(|line| {
            let (sum, file) = line.split_once("  ")?;
            Some((file.to_owned(), sum.to_owned()))
        })
        .collect()
}

fn write_sums(into: &Path, sums: &BTreeMap<String, String>) -> anyhow::Result<()> {
    let text: String = sums.iter().map(|(file, sum)| format!("{sum}  {file}\n")).collect();
    let temporary = into.join(".SHA256SUMS.tmp");
    std::fs::write(&temporary, text)?;
    std::fs::rename(&temporary, into.join("SHA256SUMS"))?;
    Ok(())
}

/// Fetches `models` into `into` from `origin`.
pub fn fetch(models: &[Model], into: &Path, origin: &Origin) -> anyhow::Result<Outcome> {
    std::fs::create_dir_all(into).with_context(|| format!("cannot create {}", into.display()))?;
    let mut sums = read_sums(into);
    let mut outcome = Outcome::default();
    for model in models {
        let target = into.join(model.file);
        let expected = model.sha256.map(str::to_owned).or_else(|| sums.get(model.file).cloned());
        if target.is_file() {
            let actual = sha256(&target)?;
            if expected.as_deref().is_none_or(|expected| expected == actual) {
                sums.entry(model.file.to_owned()).or_insert(actual);
                outcome.kept.push(model.file);
                continue;
            }
            eprintln!("xtask: {} does not match its sha256: fetching it again", target.display());
        }
        if let Some(parent) = target.parent() {
            std::fs::create_dir_all(parent)?;
        }
        let temporary = target.with_extension("part");
        let got = match origin {
            Origin::Folder(dir) => {
                let source = dir.join(model.file);
                if !source.is_file() {
                    outcome.missing.push(format!("{} (not in {})", model.file, dir.display()));
                    continue;
                }
                std::fs::copy(&source, &temporary)
                    .map(|_| ())
                    .with_context(|| format!("cannot copy {}", source.display()))
            }
            Origin::Download { base_url } => {
                let url = match (base_url, model.url) {
                    (Some(base), _) => format!("{}/{}", base.trim_end_matches('/'), model.file),
                    (None, Some(url)) => url.to_owned(),
                    (None, None) => {
                        outcome.missing.push(format!("{} (no upstream download; copy it with --from)", model.file));
                        continue;
                    }
                };
                download(&url, &temporary)
            }
        };
        if let Err(error) = got {
            let _ = std::fs::remove_file(&temporary);
            outcome.missing.push(format!("{}: {error:#}", model.file));
            continue;
        }
        let actual = sha256(&temporary)?;
        if let Some(expected) = expected.filter(|expected| *expected != actual) {
            let _ = std::fs::remove_file(&temporary);
            bail!("{}: sha256 {actual}, expected {expected}: the file was not kept", model.file);
        }
        std::fs::rename(&temporary, &target)?;
        if model.sha256.is_none() && !sums.contains_key(model.file) {
            eprintln!("xtask: {}: trusted on first download, sha256 {actual} recorded", model.file);
        }
        sums.insert(model.file.to_owned(), actual);
        outcome.fetched.push(model.file);
    }
    write_sums(into, &sums)?;
    Ok(outcome)
}

fn download(url: &str, to: &Path) -> anyhow::Result<()> {
    eprintln!("xtask: downloading {url}");
    let status = Command::new("curl")
        .args(["--fail", "--location", "--silent", "--show-error", "--retry", "2", "--output"])
        .arg(to)
        .arg(url)
        .status()
        .context("cannot run curl")?;
    anyhow::ensure!(status.success(), "curl could not download {url} ({status})");
    Ok(())
}

#[cfg(test)]
mod tests {
    use std::io::{BufRead, BufReader, Write};
    use std::net::TcpListener;

    use super::*;

    fn shared_models() -> PathBuf {
        std::env::var_os("BOTRONKA_MODELS")
            .map_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join("../../shared/models"), PathBuf::from)
    }

    /// A loopback HTTP/1.0 server for the files of `dir`; answers `requests` requests, then stops.
    fn serve(dir: PathBuf, requests: usize) -> String {
        let listener = TcpListener::bind("127.0.0.1:0").unwrap();
        let address = listener.local_addr().unwrap();
        std::thread::spawn(move || {
            for stream in listener.incoming().take(requests).flatten() {
                let mut stream = stream;
                let mut line = String::new();
                let _ = BufReader::new(&stream).read_line(&mut line);
                let path = line.split_whitespace().nth(1).unwrap_or("/").trim_start_matches('/').to_owned();
                match std::fs::read(dir.join(&path)) {
                    Ok(body) => {
                        let _ = write!(stream, "HTTP/1.0 200 OK\r\nContent-Length: {}\r\n\r\n", body.len());
                        let _ = stream.write_all(&body);
                    }
                    Err(_) => {
                        let _ = stream.write_all(b"HTTP/1.0 404 Not Found\r\nContent-Length: 0\r\n\r\n");
                    }
                }
            }
        });
        format!("http://{address}")
    }

    fn model(file: &'static str) -> Model {
        *MODELS.iter().find(|model| model.file == file).unwrap()
    }

    #[test]
    fn downloads_check_pinned_sums_record_the_others_and_keep_what_is_good() {
        let into = tempfile::tempdir().unwrap();
        let wanted = [model("face_detection_yunet.onnx"), model("ggml-tiny.en.bin")];
        let origin = Origin::Download { base_url: Some(serve(shared_models(), 10)) };
        let first = fetch(&wanted, into.path(), &origin).unwrap();
        assert_eq!(first.fetched, ["face_detection_yunet.onnx", "ggml-tiny.en.bin"]);
        let sums = read_sums(into.path());
        assert_eq!(sums["face_detection_yunet.onnx"], model("face_detection_yunet.onnx").sha256.unwrap());
        assert!(sums.contains_key("ggml-tiny.en.bin"), "trusted on first download and recorded");

        let again = fetch(&wanted, into.path(), &origin).unwrap();
        assert_eq!(again.kept.len(), 2, "nothing fetched twice");
        // A damaged file no longer matches its recorded sum: it is fetched again.
        std::fs::write(into.path().join("ggml-tiny.en.bin"), b"broken").unwrap();
        let repaired = fetch(&wanted, into.path(), &origin).unwrap();
        assert_eq!(repaired.fetched, ["ggml-tiny.en.bin"]);
    }

    #[test]
    fn a_file_that_does_not_match_its_pinned_sum_is_refused_and_not_kept() {
        let served = tempfile::tempdir().unwrap();
        std::fs::write(served.path().join("face_detection_yunet.onnx"), b"not the model").unwrap();
        let into = tempfile::tempdir().unwrap();
        let origin = Origin::Download { base_url: Some(serve(served.path().to_owned(), 2)) };
        let error = fetch(&[model("face_detection_yunet.onnx")], into.path(), &origin).unwrap_err();
        assert!(error.to_string().contains("expected 8f2383e4"), "{error}");
        assert!(!into.path().join("face_detection_yunet.onnx").exists());
        assert!(!into.path().join("face_detection_yunet.part").exists());
    }

    #[test]
    fn from_a_folder_copies_what_it_finds_and_lists_what_is_missing() {
        let into = tempfile::tempdir().unwrap();
        let outcome = fetch(MODELS, into.path(), &Origin::Folder(shared_models())).unwrap();
        assert!(outcome.fetched.contains(&"dlib_face_recognition_resnet_model_v1.onnx"));
        assert!(outcome.missing.iter().any(|missing| missing.starts_with("llm/qwen2.5-0.5b-instruct-q4_k_m.gguf")));
        assert!(into.path().join("face_detection_yunet.onnx").is_file());
    }
}
