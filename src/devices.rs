//! The devices the children drive: the robot's real parts (`rpi` builds) or the simulated world's,
//! each opened afresh whenever its child restarts, and the motors' shortest path to a stop.

use std::sync::Arc;

use botronka_actuation::MotionDevices;
use botronka_audio::{LoadTranscriber, Microphone, SimVoice, Voice};
use botronka_feedback::GpioBuzzer;
use botronka_hal::sim::{SimPin, SimRangeFinder, SimWorld};
use botronka_hal::{Buzzer, Display, HalError, RangeFinder, SimDisplay};
use botronka_perception::health::{Body, SimBody};
use botronka_perception::vision::FaceSource;

use crate::settings::Settings;
use crate::supervisor::SafeStop;

/// Opens a device afresh; called again whenever its child restarts.
pub type Open<T> = Arc<dyn Fn() -> Result<T, HalError> + Send + Sync>;

/// The hardware (or its simulation) the children drive.
#[derive(Clone)]
pub struct Devices {
    /// The wheel driver and the steering stepper, opened at each start of the motion child.
    pub motion: Open<MotionDevices>,
    /// The front distance sensor (HC-SR04 on the robot), opened at each start of the range child.
    pub range_finder: Open<Box<dyn RangeFinder>>,
    /// The OLED face panel (SSD1306 on the robot, PNG frames in the simulator), for the display child.
    pub display: Open<Box<dyn Display>>,
    /// The GPIO buzzer on `feedback.buzzer.pin`, for the buzzer child.
    pub buzzer: Open<Box<dyn Buzzer>>,
    /// The camera and face engine; `None` where this build has none.
    pub faces: Option<Arc<dyn FaceSource>>,
    /// Speech synthesis and the speaker; `None` where this build has none.
    pub voice: Option<Arc<dyn Voice>>,
    /// The microphone and the speech recogniser; `None` where this build has none (the
    /// simulator's text hearing hands transcripts to the agent directly).
    pub microphone: Option<Arc<dyn Microphone>>,
    /// Loads the speech recogniser (whisper) at each start of `stt`; `None` and `stt` idles, the robot deaf.
    pub transcriber: Option<LoadTranscriber>,
    /// Power, temperature, disk and memory readings.
    pub body: Arc<dyn Body>,
    /// Sets every motor pin low by the shortest path (escalation, `safe-stop`).
    pub safe_stop: SafeStop,
}

impl std::fmt::Debug for Devices {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Devices").finish_non_exhaustive()
    }
}

/// Every motor pin: the four wheel inputs and the four steering inputs.
pub fn motor_pins(settings: &Settings) -> [u8; 8] {
    let (w, s) = (&settings.actuation.wheels, &settings.actuation.steering);
    [w.in1, w.in2, w.in3, w.in4, s.ia1, s.ia2, s.ib1, s.ib2]
}

impl Devices {
    /// The real motor drivers on pins of the simulated world, the simulated range finder, and
    /// `faces`, the simulated camera (see `sim::camera`).
    pub fn simulated(settings: &Settings, world: &Arc<SimWorld>, faces: Arc<dyn FaceSource>) -> Devices {
        let (motion_world, range_world, stop_world) = (Arc::clone(world), Arc::clone(world), Arc::clone(world));
        let buzzer_world = Arc::clone(world);
        let buzzer_pin = settings.feedback.buzzer.pin;
        let frames = settings.sim.display_dir.clone();
        let (wheels, steering) = (settings.actuation.wheels, settings.actuation.steering.clone());
        let pins = motor_pins(settings);
        Devices {
            motion: Arc::new(move || {
                MotionDevices::wired(&wheels, &steering, |number| Ok(SimPin::new(Arc::clone(&motion_world), number)))
            }),
            range_finder: Arc::new(move || {
                Ok(Box::new(SimRangeFinder::new(Arc::clone(&range_world))) as Box<dyn RangeFinder>)
            }),
            display: Arc::new(move || Ok(Box::new(SimDisplay::new(frames.clone())) as Box<dyn Display>)),
            buzzer: Arc::new(move || {
                Ok(Box::new(GpioBuzzer::new(SimPin::new(Arc::clone(&buzzer_world), buzzer_pin))?) as Box<dyn Buzzer>)
            }),
            faces: Some(faces),
            voice: Some(Arc::new(SimVoice::default())),
            microphone: None,
            transcriber: None,
            body: Arc::new(SimBody),
            safe_stop: Arc::new(move || {
                for pin in pins {
                    stop_world.set_pin(pin, false);
                }
            }),
        }
    }
}

#[cfg(feature = "rpi")]
impl Devices {
    /// The robot's real parts: L298N and stepper on rppal pins, HC-SR04, SSD1306 on I2C, GPIO buzzer,
    /// the Pi camera, the sound card (cpal), whisper and Piper.
    /// With `actuation.motion.dry_run` the motors are only logged.
    pub fn robot(settings: &Settings) -> Devices {
        use botronka_audio::sound_card::CpalMicrophone;
        use botronka_audio::voice::SpeakingVoice;
        use botronka_feedback::Ssd1306Panel;
        use botronka_perception::hc_sr04::HcSr04;

        let output = |device: &'static str, pin: u8| -> Result<rppal::gpio::OutputPin, HalError> {
            let claim = |error: rppal::gpio::Error| HalError::Gpio { device, pin, source: Box::new(error) };
            Ok(rppal::gpio::Gpio::new().map_err(claim)?.get(pin).map_err(claim)?.into_output_low())
        };
        let (wheels, steering) = (settings.actuation.wheels, settings.actuation.steering.clone());
        let dry_run = settings.actuation.motion.dry_run;
        let range = settings.perception.range.clone();
        let display = settings.feedback.display.clone();
        let buzzer_pin = settings.feedback.buzzer.pin;
        let pins = motor_pins(settings);
        Devices {
            motion: Arc::new(move || {
                if dry_run {
                    return Ok(MotionDevices { wheels: Box::new(DryRun), steering: Box::new(DryRun) });
                }
                MotionDevices::wired(&wheels, &steering, |pin| output("motors", pin))
            }),
            range_finder: Arc::new(move || {
                let sensor = HcSr04::open(&range)
                    .map_err(|error| HalError::Unavailable { device: "HC-SR04", source: Box::new(error) })?;
                Ok(Box::new(sensor) as Box<dyn RangeFinder>)
            }),
            display: Arc::new(move || {
                Ok(Box::new(Ssd1306Panel::open(display.i2c_bus, display.address)?) as Box<dyn Display>)
            }),
            buzzer: Arc::new(move || Ok(Box::new(GpioBuzzer::new(output("buzzer", buzzer_pin)?)?) as Box<dyn Buzzer>)),
            faces: robot_faces(settings),
            voice: Some(Arc::new(SpeakingVoice::from_config(
                &settings.audio.tts,
                &settings.paths,
                botronka_audio::voice::player(&settings.audio.tts),
            ))),
            microphone: Some(Arc::new(CpalMicrophone { device: settings.audio.capture.device.clone() })),
            body: Arc::new(botronka_perception::health::PiBody { data_dir: settings.paths.data_dir.clone() }),
            transcriber: Some(botronka_audio::resident_whisper(&settings.audio, &settings.paths.models_dir)),
            safe_stop: Arc::new(move || {
                if let Err(error) = lower_motor_pins(&pins) {
                    tracing::error!(%error, "safe stop could not lower the motor pins");
                }
            }),
        }
    }
}

/// The Pi camera and the face engine; without their models nobody is ever in view (motion stays
/// locked) and the reason is logged.
#[cfg(feature = "rpi")]
fn robot_faces(settings: &Settings) -> Option<Arc<dyn FaceSource>> {
    use botronka_perception::camera::{CameraFaces, PipeCamera};
    use botronka_perception::face::FaceEngine;

    let vision = &settings.perception.vision;
    match FaceEngine::from_config(vision, &settings.paths) {
        Ok(engine) => {
            let camera = PipeCamera::rpicam(vision.width, vision.height, vision.detect_fps);
            Some(Arc::new(CameraFaces::new(Box::new(camera), Arc::new(engine))))
        }
        Err(error) => {
            tracing::error!(%error, "no face engine: nobody will be recognised");
            None
        }
    }
}

/// Motors that only log what they are told (`actuation.motion.dry_run`, for bench testing).
#[cfg(feature = "rpi")]
struct DryRun;

#[cfg(feature = "rpi")]
impl botronka_hal::Wheels for DryRun {
    fn drive(&mut self, command: botronka_hal::WheelCommand) -> Result<(), HalError> {
        tracing::info!(?command, "dry run: wheels");
        Ok(())
    }
}

#[cfg(feature = "rpi")]
impl botronka_hal::Steering for DryRun {
    fn step_towards(&mut self, side: botronka_hal::SteerSide) -> Result<bool, HalError> {
        tracing::debug!(?side, "dry run: steering");
        Ok(false)
    }

    fn release(&mut self) -> Result<(), HalError> {
        Ok(())
    }
}

/// Sets the motor pins low on the real GPIO and leaves them so when the process exits.
#[cfg(feature = "rpi")]
pub fn lower_motor_pins(pins: &[u8]) -> anyhow::Result<()> {
    use anyhow::Context as _;
    let gpio = rppal::gpio::Gpio::new().context("cannot open the GPIO")?;
    // Every pin is tried: one that cannot be claimed must not leave the others driving.
    let mut failed = Vec::new();
    for &number in pins {
        match gpio.get(number) {
            Ok(pin) => pin.into_output_low().set_reset_on_drop(false),
            Err(error) => failed.push(format!("GPIO {number}: {error}")),
        }
    }
    anyhow::ensure!(failed.is_empty(), "could not lower {}", failed.join("; "));
    Ok(())
}

/// Without the `rpi` feature there are no real pins to lower.
#[cfg(not(feature = "rpi"))]
pub fn lower_motor_pins(_pins: &[u8]) -> anyhow::Result<()> {
    anyhow::bail!("this build has no GPIO access (built without the `rpi` feature); use --sim for the simulator")
}
