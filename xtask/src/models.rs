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
//!
//! The default face embedder has no upstream ONNX: dlib publishes its network in its own format
//! (`dlib_face_recognition_resnet_model_v1.dat.bz2`). That file is fetched, unpacked with `bunzip2`,
//! checked against its pinned sum, and converted by [`crate::dlib::convert`]; the result is
//! byte-identical to the ONNX file in `../shared/models`, so the pinned ONNX sum checks it too.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Command;

use anyhow::{Context, bail};

/// One model file of the robot.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct Model {
    /// Its name in the models folder.
    pub file: &'static str,
    /// Its upstream home; `None`: only copied with `--from`.
    pub url: Option<&'static str>,
    /// Its sha256, where the upstream file is known.
    pub sha256: Option<&'static str>,
    /// How the upstream file becomes the model file.
    pub form: Form,
}

/// What is downloaded for a model.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Form {
    /// The model file itself.
    AsIs,
    /// dlib's own serialisation of its face network, bzip2-compressed: `archive` upstream (and in
    /// a mirror or `--from` folder, where the unpacked `.dat` is taken too), converted to ONNX.
    DlibNetwork { archive: &'static str, dat_sha256: &'static str },
}

/// dlib's face recognition network as dlib publishes it.
const DLIB_ARCHIVE: &str = "dlib_face_recognition_resnet_model_v1.dat.bz2";

pub(crate) const MODELS: &[Model] = &[
    Model {
        file: "ggml-tiny.en.bin",
        url: Some("https://huggingface.co/ggerganov/whisper.cpp/resolve/main/ggml-tiny.en.bin"),
        sha256: None,
        form: Form::AsIs,
    },
    Model {
        file: "ggml-tiny.en-q8_0.bin",
        url: Some("https://huggingface.co/ggerganov/whisper.cpp/resolve/main/ggml-tiny.en-q8_0.bin"),
        sha256: None,
        form: Form::AsIs,
    },
    Model {
        file: "ggml-small.en.bin",
        url: Some("https://huggingface.co/ggerganov/whisper.cpp/resolve/main/ggml-small.en.bin"),
        sha256: None,
        form: Form::AsIs,
    },
    Model {
        file: "face_detection_yunet.onnx",
        url: Some(
            "https://github.com/opencv/opencv_zoo/raw/main/models/face_detection_yunet/face_detection_yunet_2023mar.onnx",
        ),
        sha256: Some("8f2383e4dd3cfbb4553ea8718107fc0423210dc964f9f4280604804ed2552fa4"),
        form: Form::AsIs,
    },
    Model {
        file: "face_recognition_sface_2021dec.onnx",
        url: Some(
            "https://github.com/opencv/opencv_zoo/raw/main/models/face_recognition_sface/face_recognition_sface_2021dec.onnx",
        ),
        sha256: None,
        form: Form::AsIs,
    },
    Model {
        file: "dlib_face_recognition_resnet_model_v1.onnx",
        url: Some("http://dlib.net/files/dlib_face_recognition_resnet_model_v1.dat.bz2"),
        sha256: Some("58c1b6b36f58e93406ecbb256b5ff92abe41300845f3905178fc5cd2cabf65a4"),
        form: Form::DlibNetwork {
            archive: DLIB_ARCHIVE,
            dat_sha256: "55533b28a95800a551ba546ba62fe69625c7e95a7061c338adffead08719da30",
        },
    },
    Model {
        file: "en_US-lessac-medium.onnx",
        url: Some(
            "https://huggingface.co/rhasspy/piper-voices/resolve/v1.0.0/en/en_US/lessac/medium/en_US-lessac-medium.onnx",
        ),
        sha256: None,
        form: Form::AsIs,
    },
    Model {
        file: "en_US-lessac-medium.onnx.json",
        url: Some(
            "https://huggingface.co/rhasspy/piper-voices/resolve/v1.0.0/en/en_US/lessac/medium/en_US-lessac-medium.onnx.json",
        ),
        sha256: None,
        form: Form::AsIs,
    },
];

/// Where the files come from.
#[derive(Clone, Debug, PartialEq, Eq)]
pub(crate) enum Origin {
    /// Their upstream homes, or every file from one base URL.
    Download { base_url: Option<String> },
    /// Copied from a folder; nothing is downloaded.
    Folder(PathBuf),
}

/// What happened to each model.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub(crate) struct Outcome {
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
pub(crate) fn fetch(models: &[Model], into: &Path, origin: &Origin) -> anyhow::Result<Outcome> {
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
                let Some(source) = folder_source(dir, model) else {
                    outcome.missing.push(format!("{} (not in {})", model.file, dir.display()));
                    continue;
                };
                std::fs::copy(&source, &temporary)
                    .map(|_| ())
                    .with_context(|| format!("cannot copy {}", source.display()))
                    .and_then(|()| if source.ends_with(model.file) { Ok(()) } else { unpack(model, &temporary) })
            }
            Origin::Download { base_url } => {
                let url = match (base_url, model.url) {
                    (Some(base), _) => format!("{}/{}", base.trim_end_matches('/'), upstream_name(model)),
                    (None, Some(url)) => url.to_owned(),
                    (None, None) => {
                        outcome.missing.push(format!("{} (no upstream download; copy it with --from)", model.file));
                        continue;
                    }
                };
                download(&url, &temporary).and_then(|()| unpack(model, &temporary))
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

/// The name of what is downloaded for `model`.
fn upstream_name(model: &Model) -> &'static str {
    match model.form {
        Form::AsIs => model.file,
        Form::DlibNetwork { archive, .. } => archive,
    }
}

/// In a `--from` folder: the model file itself, else (for a converted model) its archive or the
/// unpacked `.dat`.
fn folder_source(dir: &Path, model: &Model) -> Option<PathBuf> {
    let mut names = vec![model.file];
    if let Form::DlibNetwork { archive, .. } = model.form {
        names.extend([archive, archive.trim_end_matches(".bz2")]);
    }
    names.into_iter().map(|name| dir.join(name)).find(|path| path.is_file())
}

/// Turns what was fetched into the model file, in place: dlib's network is unpacked (when it is
/// still compressed), checked against its pinned sum and converted to ONNX.
fn unpack(model: &Model, fetched: &Path) -> anyhow::Result<()> {
    let Form::DlibNetwork { dat_sha256, .. } = model.form else { return Ok(()) };
    let mut dat = std::fs::read(fetched).with_context(|| format!("cannot read {}", fetched.display()))?;
    if dat.starts_with(b"BZh") {
        let out = Command::new("bunzip2")
            .arg("--stdout")
            .arg(fetched)
            .output()
            .context("cannot run bunzip2 (Debian's bzip2 package)")?;
        anyhow::ensure!(
            out.status.success(),
            "{} is not a bzip2 file: {}",
            fetched.display(),
            String::from_utf8_lossy(&out.stderr).trim()
        );
        dat = out.stdout;
    }
    std::fs::write(fetched, &dat)?;
    let actual = sha256(fetched)?;
    anyhow::ensure!(
        actual == dat_sha256,
        "{}: the unpacked network has sha256 {actual}, expected {dat_sha256}",
        upstream_name(model)
    );
    let onnx = crate::dlib::convert(&dat).map_err(|error| anyhow::anyhow!("{}: {error}", upstream_name(model)))?;
    std::fs::write(fetched, onnx).with_context(|| format!("cannot write {}", fetched.display()))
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

    /// dlib's network as dlib publishes it (the registry package `face-recognition-models` ships
    /// the same `.dat`; `cargo xtask test` points BOTRONKA_DLIB_DAT at it), compressed as upstream,
    /// served on loopback, fetched and converted: byte for byte the reference ONNX, so its
    /// embeddings on the fixture photos are the reference's exactly.
    #[test]
    #[ignore = "real engine: cargo xtask test"]
    fn the_dlib_network_is_fetched_as_dlib_publishes_it_and_converted_to_the_reference_onnx() {
        let dat =
            PathBuf::from(std::env::var_os("BOTRONKA_DLIB_DAT").expect("BOTRONKA_DLIB_DAT: run cargo xtask test"));
        let served = tempfile::tempdir().unwrap();
        let compressed = Command::new("bzip2").arg("--stdout").arg(&dat).output().expect("bzip2 runs");
        assert!(compressed.status.success());
        std::fs::write(served.path().join(DLIB_ARCHIVE), compressed.stdout).unwrap();
        let into = tempfile::tempdir().unwrap();
        let wanted = [model("dlib_face_recognition_resnet_model_v1.onnx")];
        let origin = Origin::Download { base_url: Some(serve(served.path().to_owned(), 2)) };
        let outcome = fetch(&wanted, into.path(), &origin).unwrap();
        assert_eq!(outcome.fetched, ["dlib_face_recognition_resnet_model_v1.onnx"], "{outcome:?}");
        let converted = std::fs::read(into.path().join("dlib_face_recognition_resnet_model_v1.onnx")).unwrap();
        let reference = std::fs::read(shared_models().join("dlib_face_recognition_resnet_model_v1.onnx")).unwrap();
        assert!(converted == reference, "the converted network differs from the reference ONNX");
        assert!(!into.path().join("dlib_face_recognition_resnet_model_v1.part").exists());
        // From a folder holding only the unpacked .dat, the same file.
        let folder = tempfile::tempdir().unwrap();
        std::fs::copy(&dat, folder.path().join("dlib_face_recognition_resnet_model_v1.dat")).unwrap();
        let again = tempfile::tempdir().unwrap();
        fetch(&wanted, again.path(), &Origin::Folder(folder.path().to_owned())).unwrap();
        assert!(std::fs::read(again.path().join("dlib_face_recognition_resnet_model_v1.onnx")).unwrap() == reference);
        // A different network is refused and nothing is kept.
        let mut other = std::fs::read(&dat).unwrap();
        other[1000] ^= 0xff;
        std::fs::write(folder.path().join("dlib_face_recognition_resnet_model_v1.dat"), other).unwrap();
        let refused = tempfile::tempdir().unwrap();
        let outcome = fetch(&wanted, refused.path(), &Origin::Folder(folder.path().to_owned())).unwrap();
        assert!(outcome.missing.iter().any(|m| m.contains("expected 55533b28")), "{outcome:?}");
        assert!(!refused.path().join("dlib_face_recognition_resnet_model_v1.onnx").exists());
    }

    #[test]
    fn from_a_folder_copies_what_it_finds_and_lists_what_is_missing() {
        let into = tempfile::tempdir().unwrap();
        let outcome = fetch(MODELS, into.path(), &Origin::Folder(shared_models())).unwrap();
        assert!(outcome.fetched.contains(&"dlib_face_recognition_resnet_model_v1.onnx"));
        assert!(outcome.missing.iter().any(|missing| missing.starts_with("ggml-small.en.bin")));
        assert!(into.path().join("face_detection_yunet.onnx").is_file());
    }
}
