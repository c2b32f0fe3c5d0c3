//! Motor drivers, generic over `embedded-hal` output pins: rppal's on the robot, the `SimWorld`'s in
//! the simulator, `embedded-hal-mock`'s in the truth-table tests.

use botronka_hal::{HalError, SteerSide, Steering, WheelCommand, WheelPins, Wheels};
use embedded_hal::digital::{OutputPin, PinState};

use crate::{MotionDevices, SteeringConfig};

impl MotionDevices {
    /// The L298N on `wheels` and the stepper on `steering`'s pins, each opened by `pin`: the one
    /// wiring of the motors, on the robot's GPIO and on the simulated world's alike.
    pub fn wired<P: OutputPin + Send + 'static>(
        wheels: &WheelPins,
        steering: &SteeringConfig,
        mut pin: impl FnMut(u8) -> Result<P, HalError>,
    ) -> Result<MotionDevices, HalError> {
        let wheels = L298nWheels::new(pin(wheels.in1)?, pin(wheels.in2)?, pin(wheels.in3)?, pin(wheels.in4)?)?;
        let (ia1, ia2, ib1, ib2) = (pin(steering.ia1)?, pin(steering.ia2)?, pin(steering.ib1)?, pin(steering.ib2)?);
        let steering = StepperSteering::new(ia1, ia2, ib1, ib2, steering.invert, steering.steps_per_90)?;
        Ok(MotionDevices { wheels: Box::new(wheels), steering: Box::new(steering) })
    }
}

/// An L298N dual H-bridge driving the left (IN1/IN2) and right (IN3/IN4) wheels at full speed:
/// ENA/ENB are tied high, so the four inputs only choose a direction.
#[derive(Debug)]
pub struct L298nWheels<P> {
    in1: P,
    in2: P,
    in3: P,
    in4: P,
}

impl<P: OutputPin + Send> L298nWheels<P> {
    /// Takes the four input pins and stops the wheels.
    pub fn new(in1: P, in2: P, in3: P, in4: P) -> Result<L298nWheels<P>, HalError> {
        let mut wheels = L298nWheels { in1, in2, in3, in4 };
        wheels.drive(WheelCommand::Stop)?;
        Ok(wheels)
    }

    /// The levels of IN1–IN4 for a command: each side's pair picks its direction, and stop sets all
    /// four low, which with the enables high is the L298N's fast stop (each motor braked).
    pub fn levels(command: WheelCommand) -> [bool; 4] {
        match command {
            WheelCommand::Forward => [true, false, true, false],
            WheelCommand::Backward => [false, true, false, true],
            WheelCommand::SpinLeft => [false, true, true, false],
            WheelCommand::SpinRight => [true, false, false, true],
            WheelCommand::Stop => [false, false, false, false],
        }
    }
}

impl<P: OutputPin + Send> Wheels for L298nWheels<P> {
    fn drive(&mut self, command: WheelCommand) -> Result<(), HalError> {
        let [a, b, c, d] = Self::levels(command);
        // Lower the pins that go low first, so a reversal never passes through both inputs high.
        let mut pins = [
            ("IN1", &mut self.in1, a),
            ("IN2", &mut self.in2, b),
            ("IN3", &mut self.in3, c),
            ("IN4", &mut self.in4, d),
        ];
        pins.sort_by_key(|(_, _, high)| *high);
        for (name, pin, high) in pins {
            pin.set_state(PinState::from(high)).map_err(|error| HalError::pin("L298N", name, &error))?;
        }
        Ok(())
    }
}

/// Full-step phases of the bipolar stepper as (coil A, coil B) polarity, in stepping order: one
/// coil's polarity flips at each step.
const PHASES: [(bool, bool); 4] = [(true, true), (false, true), (false, false), (true, false)];

/// The steering stepper: two L9110S boards driven as one bipolar full-step motor.
///
/// It keeps its phase between moves, so a new move never starts on the wrong phase and loses
/// steps, and it counts its position, so it never steps past ±90°; `release` de-energises the
/// coils.
#[derive(Debug)]
pub struct StepperSteering<P> {
    ia1: P,
    ia2: P,
    ib1: P,
    ib2: P,
    invert: bool,
    phase: usize,
    /// Steps from centre; positive is right.
    position: i32,
    limit: i32,
    energised: bool,
}

impl<P: OutputPin + Send> StepperSteering<P> {
    /// `steps_per_90` full steps swing the steering from centre to one side.
    pub fn new(
        ia1: P,
        ia2: P,
        ib1: P,
        ib2: P,
        invert: bool,
        steps_per_90: u32,
    ) -> Result<StepperSteering<P>, HalError> {
        let limit = i32::try_from(steps_per_90).unwrap_or(i32::MAX);
        let mut steering =
            StepperSteering { ia1, ia2, ib1, ib2, invert, phase: 0, position: 0, limit, energised: true };
        steering.release()?;
        Ok(steering)
    }

    /// Steps from centre (positive: right).
    pub fn position(&self) -> i32 {
        self.position
    }

    /// The position of a side, in steps from centre.
    pub fn target(&self, side: SteerSide) -> i32 {
        side.sign() * self.limit
    }

    /// One full step towards `target`; returns whether it moved (false once there).
    pub fn step_towards(&mut self, target: i32) -> Result<bool, HalError> {
        let target = target.clamp(-self.limit, self.limit);
        let direction = (target - self.position).signum();
        if direction == 0 {
            return Ok(false);
        }
        let forward = (direction > 0) != self.invert;
        self.phase =
            if forward { (self.phase + 1) % PHASES.len() } else { (self.phase + PHASES.len() - 1) % PHASES.len() };
        self.position += direction;
        self.energise(PHASES[self.phase])?;
        Ok(true)
    }

    /// De-energises both coils (all four inputs low).
    pub fn release(&mut self) -> Result<(), HalError> {
        for (name, pin) in
            [("IA1", &mut self.ia1), ("IA2", &mut self.ia2), ("IB1", &mut self.ib1), ("IB2", &mut self.ib2)]
        {
            pin.set_low().map_err(|error| coil_error(name, &error))?;
        }
        self.energised = false;
        Ok(())
    }

    /// Whether a coil is driven: true after a step, false after [`Self::release`].
    pub fn energised(&self) -> bool {
        self.energised
    }

    fn energise(&mut self, (a, b): (bool, bool)) -> Result<(), HalError> {
        // Coil A positive: IA1 high, IA2 low; negative: the reverse. Coil B likewise on IB1/IB2.
        self.ia1.set_state(PinState::from(a)).map_err(|error| coil_error("IA1", &error))?;
        self.ia2.set_state(PinState::from(!a)).map_err(|error| coil_error("IA2", &error))?;
        self.ib1.set_state(PinState::from(b)).map_err(|error| coil_error("IB1", &error))?;
        self.ib2.set_state(PinState::from(!b)).map_err(|error| coil_error("IB2", &error))?;
        self.energised = true;
        Ok(())
    }
}

impl<P: OutputPin + Send> Steering for StepperSteering<P> {
    fn step_towards(&mut self, side: SteerSide) -> Result<bool, HalError> {
        let target = self.target(side);
        StepperSteering::step_towards(self, target)
    }

    fn release(&mut self) -> Result<(), HalError> {
        StepperSteering::release(self)
    }
}

fn coil_error(pin: &'static str, error: &impl std::fmt::Debug) -> HalError {
    HalError::pin("stepper", pin, error)
}

#[cfg(test)]
mod tests {
    use super::*;
    use embedded_hal_mock::eh1::digital::{Mock, State, Transaction};

    fn expect(states: &[State]) -> Vec<Transaction> {
        states.iter().map(|state| Transaction::set(*state)).collect()
    }

    /// Levels each pin goes through, given the sequence of wheel commands after construction.
    fn wheels_with(sequence: &[[bool; 4]]) -> ([Mock; 4], L298nWheels<Mock>) {
        let mut per_pin: [Vec<State>; 4] = Default::default();
        for levels in std::iter::once([false; 4]).chain(sequence.iter().copied()) {
            for (pin, high) in levels.into_iter().enumerate() {
                per_pin[pin].push(if high { State::High } else { State::Low });
            }
        }
        let mocks = per_pin.map(|states| Mock::new(&expect(&states)));
        let [a, b, c, d] = mocks.clone();
        (mocks, L298nWheels::new(a, b, c, d).expect("stops at start"))
    }

    #[test]
    fn the_l298n_truth_table() {
        let commands = [
            WheelCommand::Forward,
            WheelCommand::Backward,
            WheelCommand::SpinLeft,
            WheelCommand::SpinRight,
            WheelCommand::Stop,
        ];
        let table: Vec<[bool; 4]> = commands.iter().map(|c| L298nWheels::<Mock>::levels(*c)).collect();
        assert_eq!(
            table,
            [
                [true, false, true, false],
                [false, true, false, true],
                [false, true, true, false],
                [true, false, false, true],
                [false, false, false, false],
            ]
        );
        let (mut mocks, mut wheels) = wheels_with(&table);
        for command in commands {
            wheels.drive(command).expect("drives");
        }
        for mock in &mut mocks {
            mock.done();
        }
    }

    #[test]
    fn a_pin_that_fails_is_named_by_its_part_and_role_with_its_cause() {
        use embedded_hal_mock::eh1::MockError;
        let failing = Mock::new(&[Transaction::set(State::Low).with_error(MockError::Io(std::io::ErrorKind::Other))]);
        let mut mocks = [failing, Mock::new(&[]), Mock::new(&[]), Mock::new(&[])];
        let [a, b, c, d] = mocks.clone();
        let error = L298nWheels::new(a, b, c, d).expect_err("IN1 cannot be set");
        assert!(matches!(error, HalError::Pin { device: "L298N", pin: "IN1", .. }), "{error:?}");
        assert_eq!(error.to_string(), "L298N: cannot switch IN1: Io(Other)");
        assert!(std::error::Error::source(&error).is_some(), "the pin's own error is kept");
        for mock in &mut mocks {
            mock.done();
        }
    }

    fn coil_states(phases: &[(bool, bool)]) -> [Vec<State>; 4] {
        let level = |high: bool| if high { State::High } else { State::Low };
        let mut per_pin: [Vec<State>; 4] = [vec![State::Low], vec![State::Low], vec![State::Low], vec![State::Low]];
        for &(a, b) in phases {
            for (pin, high) in [a, !a, b, !b].into_iter().enumerate() {
                per_pin[pin].push(level(high));
            }
        }
        per_pin
    }

    #[test]
    fn the_stepper_keeps_its_phase_between_moves_and_stops_at_the_limits() {
        // 2 steps per side: right twice (limit), once more (refused), then left four times to the other limit.
        let phases = [PHASES[1], PHASES[2], PHASES[1], PHASES[0], PHASES[3], PHASES[2]];
        let per_pin = coil_states(&phases);
        let mocks: Vec<Mock> = per_pin.iter().map(|states| Mock::new(&expect(states))).collect();
        let [a, b, c, d]: [Mock; 4] = mocks.clone().try_into().expect("four pins");
        let mut steering = StepperSteering::new(a, b, c, d, false, 2).expect("released at start");
        assert!(!steering.energised());
        let right = steering.target(SteerSide::Right);
        while steering.step_towards(right).expect("steps") {}
        assert_eq!(steering.position(), 2);
        assert!(!steering.step_towards(right + 3).expect("clamped"), "never beyond +90°");
        let left = steering.target(SteerSide::Left);
        while steering.step_towards(left).expect("steps") {}
        assert_eq!(steering.position(), -2);
        for mut mock in mocks {
            mock.done();
        }
    }

    #[test]
    fn release_sets_every_coil_pin_low() {
        let per_pin = coil_states(&[PHASES[1]]);
        let mocks: Vec<Mock> = per_pin
            .iter()
            .map(|states| {
                let mut with_release = states.clone();
                with_release.push(State::Low);
                Mock::new(&expect(&with_release))
            })
            .collect();
        let [a, b, c, d]: [Mock; 4] = mocks.clone().try_into().expect("four pins");
        let mut steering = StepperSteering::new(a, b, c, d, false, 50).expect("released");
        steering.step_towards(1).expect("steps");
        assert!(steering.energised());
        steering.release().expect("released");
        assert!(!steering.energised());
        for mut mock in mocks {
            mock.done();
        }
    }
}
