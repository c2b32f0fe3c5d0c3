//! Cameras: the Pi camera through `rpicam-vid` (raw YUV420 frames on a pipe), and the face source
//! that runs the face engine on the newest frame.
//!
//! A reader thread keeps only the newest frame, so a slow face engine never works on stale video;
//! a producer that exits is started afresh on the next frame asked for; when it gives nothing or
//! stalls, [`Camera::frame`] fails and the vision child reports `VisionFailed` until frames come again.

use std::io::Read as _;
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Condvar, Mutex};
use std::time::Duration;

use image::RgbImage;

use crate::face::FaceEngine;
use crate::people::Metric;
use crate::vision::{FaceSource, SeenFace, SightError};

/// Something that gives the newest frame.
pub trait Camera: Send + Sync + std::fmt::Debug {
    /// The newest frame as RGB; [`PipeCamera`] waits up to its timeout for one it has not given yet.
    fn frame(&self) -> Result<RgbImage, CameraError>;
}

/// Why a camera gave no frame; names the camera's program.
#[derive(Debug, thiserror::Error)]
pub enum CameraError {
    /// The producer command is empty, so there is no program to run.
    #[error("no camera command configured")]
    NotConfigured,
    /// Spawning the producer, or its reader thread, failed.
    #[error("cannot start the camera ({program}): {source}")]
    Start {
        /// The producer's program; for a reader thread that did not start, `<program>'s reader thread`.
        program: String,
        /// Why spawning failed (e.g. the program is not installed).
        source: std::io::Error,
    },
    /// The producer was spawned but cannot be used.
    #[error("cannot start the camera ({program}): {problem}")]
    Started {
        /// The producer's program.
        program: String,
        /// What is wrong with it, e.g. "it has no output".
        problem: &'static str,
    },
    /// Polling the running producer for its exit failed.
    #[error("cannot tell whether the camera ({program}) still runs: {source}")]
    Process {
        /// The producer's program.
        program: String,
        /// What `try_wait` on the child process returned.
        source: std::io::Error,
    },
    /// No new frame arrived within the camera's timeout (the value carried).
    #[error("no frame from the camera for {0:?}")]
    NoFrame(Duration),
    /// Its output ended (`reason`: what reading it said).
    #[error("the camera ({program}) stopped: {reason}")]
    Stopped {
        /// The producer's program, or a fake camera's description.
        program: String,
        /// Why reading stopped, e.g. the read error, or "its output ended".
        reason: String,
    },
}

/// I420 (planar YUV 4:2:0, BT.601 limited range) to RGB.
pub fn yuv420_to_rgb(yuv: &[u8], width: usize, height: usize) -> RgbImage {
    let (luma, chroma_w) = (width * height, width.div_ceil(2));
    let chroma = chroma_w * height.div_ceil(2);
    let mut rgb = RgbImage::new(width as u32, height as u32);
    for (x, y, pixel) in rgb.enumerate_pixels_mut() {
        let (x, y) = (x as usize, y as usize);
        let at = |index: usize| f32::from(yuv.get(index).copied().unwrap_or(128));
        let c = at(y * width + x) - 16.0;
        let chroma_at = (y / 2) * chroma_w + x / 2;
        let d = at(luma + chroma_at) - 128.0;
        let e = at(luma + chroma + chroma_at) - 128.0;
        let clamp = |v: f32| v.round().clamp(0.0, 255.0) as u8;
        pixel.0 =
            [clamp(1.164 * c + 1.596 * e), clamp(1.164 * c - 0.392 * d - 0.813 * e), clamp(1.164 * c + 2.017 * d)];
    }
    rgb
}

/// RGB to I420, for the fake producer of the tests and the simulator.
pub fn rgb_to_yuv420(rgb: &RgbImage) -> Vec<u8> {
    let (width, height) = (rgb.width() as usize, rgb.height() as usize);
    let (chroma_w, chroma_h) = (width.div_ceil(2), height.div_ceil(2));
    let mut yuv = vec![0u8; width * height + 2 * chroma_w * chroma_h];
    let clamp = |v: f32| v.round().clamp(0.0, 255.0) as u8;
    for (x, y, pixel) in rgb.enumerate_pixels() {
        let [r, g, b] = pixel.0.map(f32::from);
        yuv[y as usize * width + x as usize] = clamp(16.0 + 0.257 * r + 0.504 * g + 0.098 * b);
        if x % 2 == 0 && y % 2 == 0 {
            let at = (y as usize / 2) * chroma_w + x as usize / 2;
            yuv[width * height + at] = clamp(128.0 - 0.148 * r - 0.291 * g + 0.439 * b);
            yuv[width * height + chroma_w * chroma_h + at] = clamp(128.0 + 0.439 * r - 0.368 * g - 0.071 * b);
        }
    }
    yuv
}

/// Newest frame and whether the producer is still running.
#[derive(Default)]
struct Latest {
    frame: Option<(u64, Vec<u8>)>,
    ended: Option<String>,
    /// Which run of the producer is current: a reader of an earlier run changes nothing.
    run: u64,
}

/// A camera whose frames come raw on a producer's stdout: `rpicam-vid --codec yuv420 -o -` on the Pi.
pub struct PipeCamera {
    command: Vec<String>,
    width: usize,
    height: usize,
    timeout: Duration,
    state: Arc<(Mutex<Latest>, Condvar)>,
    child: Mutex<Option<Child>>,
    taken: Mutex<u64>,
}

impl std::fmt::Debug for PipeCamera {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("PipeCamera").field("command", &self.command).finish_non_exhaustive()
    }
}

impl PipeCamera {
    /// The Pi camera at `width`×`height`, `fps` frames a second.
    pub fn rpicam(width: u32, height: u32, fps: f64) -> PipeCamera {
        let command = [
            "rpicam-vid",
            "-t",
            "0",
            "-n",
            "--codec",
            "yuv420",
            "--width",
            &width.to_string(),
            "--height",
            &height.to_string(),
            "--framerate",
            &format!("{fps}"),
            "-o",
            "-",
        ]
        .map(str::to_owned)
        .to_vec();
        PipeCamera::new(command, width, height, Duration::from_secs(2))
    }

    /// Frames of `width`×`height` I420 from `command`'s stdout; no frame for `timeout` is a failure.
    pub fn new(command: Vec<String>, width: u32, height: u32, timeout: Duration) -> PipeCamera {
        PipeCamera {
            command,
            width: width as usize,
            height: height as usize,
            timeout,
            state: Arc::default(),
            child: Mutex::new(None),
            taken: Mutex::new(0),
        }
    }

    /// Starts the producer and its reader thread when none runs.
    fn ensure_running(&self) -> Result<(), CameraError> {
        let mut child = self.child.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
        let ended = self.state.0.lock().unwrap_or_else(std::sync::PoisonError::into_inner).ended.is_some();
        if let Some(running) = child.as_mut() {
            let exited =
                running.try_wait().map_err(|source| CameraError::Process { program: self.program(), source })?;
            if !ended && exited.is_none() {
                return Ok(());
            }
            // Its output ended: make sure it is gone before the next run.
            let _ = running.kill();
            let _ = running.wait();
        }
        let (program, args) = self.command.split_first().ok_or(CameraError::NotConfigured)?;
        let mut started = Command::new(program)
            .args(args)
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::null())
            .spawn()
            .map_err(|source| CameraError::Start { program: program.clone(), source })?;
        let no_output = || CameraError::Started { program: program.clone(), problem: "it has no output" };
        let mut stdout = started.stdout.take().ok_or_else(no_output)?;
        let frame_len = self.width * self.height + 2 * self.width.div_ceil(2) * self.height.div_ceil(2);
        let state = Arc::clone(&self.state);
        let run = {
            let mut latest = state.0.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
            latest.ended = None;
            latest.run += 1;
            latest.run
        };
        std::thread::Builder::new()
            .name("camera".into())
            .spawn(move || {
                loop {
                    let mut buffer = vec![0u8; frame_len];
                    let read = stdout.read_exact(&mut buffer);
                    let mut latest = state.0.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
                    if latest.run != run {
                        return;
                    }
                    if let Err(error) = read {
                        latest.ended = Some(error.to_string());
                        state.1.notify_all();
                        return;
                    }
                    // Frames are numbered across restarts of the producer.
                    let count = latest.frame.as_ref().map_or(1, |(count, _)| count + 1);
                    latest.frame = Some((count, buffer));
                    state.1.notify_all();
                }
            })
            .map_err(|source| CameraError::Start { program: format!("{program}'s reader thread"), source })?;
        *child = Some(started);
        Ok(())
    }

    /// The producer's program, naming the camera in errors.
    fn program(&self) -> String {
        self.command.first().cloned().unwrap_or_default()
    }
}

impl Camera for PipeCamera {
    /// The newest frame not yet taken, waiting up to the timeout for it.
    fn frame(&self) -> Result<RgbImage, CameraError> {
        self.ensure_running()?;
        let mut taken = self.taken.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
        let (lock, arrived) = &*self.state;
        let latest = lock.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
        let (latest, timed_out) = arrived
            .wait_timeout_while(latest, self.timeout, |latest| {
                latest.ended.is_none() && latest.frame.as_ref().is_none_or(|(count, _)| *count == *taken)
            })
            .unwrap_or_else(std::sync::PoisonError::into_inner);
        match &latest.frame {
            Some((count, yuv)) if *count != *taken => {
                *taken = *count;
                Ok(yuv420_to_rgb(yuv, self.width, self.height))
            }
            _ if timed_out.timed_out() => Err(CameraError::NoFrame(self.timeout)),
            _ => Err(CameraError::Stopped {
                program: self.program(),
                reason: latest.ended.clone().unwrap_or_else(|| "its output ended".into()),
            }),
        }
    }
}

impl Drop for PipeCamera {
    fn drop(&mut self) {
        if let Some(mut child) = self.child.lock().unwrap_or_else(std::sync::PoisonError::into_inner).take() {
            let _ = child.kill();
            let _ = child.wait();
        }
    }
}

/// The robot's face source: the face engine on the camera's newest frame.
#[derive(Debug)]
pub struct CameraFaces {
    camera: Box<dyn Camera>,
    engine: Arc<FaceEngine>,
}

impl CameraFaces {
    /// Faces found by `engine` on the frames of `camera`.
    pub fn new(camera: Box<dyn Camera>, engine: Arc<FaceEngine>) -> CameraFaces {
        CameraFaces { camera, engine }
    }
}

impl FaceSource for CameraFaces {
    fn model(&self) -> &str {
        self.engine.embedder().name()
    }

    fn metric(&self) -> Metric {
        self.engine.embedder().metric()
    }

    fn faces(&self) -> Result<Vec<SeenFace>, SightError> {
        let frame = self.camera.frame()?;
        Ok(self.engine.seen(&frame)?)
    }

    fn snapshot(&self) -> Result<Option<RgbImage>, SightError> {
        Ok(self.camera.frame().map(Some)?)
    }

    /// Detection only, on the frame at half size (320×240 from the default 640×480).
    fn count(&self) -> Result<usize, SightError> {
        let frame = self.camera.frame()?;
        let (width, height) = ((frame.width() / 2).max(1), (frame.height() / 2).max(1));
        let small = image::imageops::resize(&frame, width, height, image::imageops::FilterType::Triangle);
        Ok(self.engine.detect(&small).map(|faces| faces.len())?)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn yuv_round_trips_within_rounding() {
        // Colour is constant within each 2×2 block (I420 keeps one chroma sample per block).
        let mut rgb = RgbImage::new(4, 2);
        for (x, _, pixel) in rgb.enumerate_pixels_mut() {
            let block = (x / 2) as u8;
            pixel.0 = [60 + 90 * block, 120, 200 - 80 * block];
        }
        let back = yuv420_to_rgb(&rgb_to_yuv420(&rgb), 4, 2);
        for (a, b) in rgb.pixels().zip(back.pixels()) {
            for channel in 0..3 {
                assert!((i16::from(a[channel]) - i16::from(b[channel])).abs() <= 2, "{a:?} vs {b:?}");
            }
        }
    }
}
