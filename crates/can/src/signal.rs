//! The bench signals: the typed contract between the signal map, the plant node, the emulated
//! ECU and the recorder.
//!
//! [`BenchSignal`] is the one list of bench signal names. A map names them as text
//! (`[[signal]] name = "draft_n"`); [`crate::MappedCodec::new`] resolves each name once, at
//! load, and refuses a name outside this list with its `file:line:column` and the valid names.
//! After that the nodes address signals by [`BenchSignal`] (a slot index, see
//! [`BenchSignal::index`] and [`SignalValues`]), never by string.

use std::fmt;

macro_rules! bench_signals {
    ($( $(#[$doc:meta])* $variant:ident = $name:literal, )+) => {
        /// A bench signal (SI units, the unit suffix in its name). Which message carries it,
        /// if any, is the signal map's business.
        #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
        pub enum BenchSignal {
            $( $(#[$doc])* $variant, )+
        }

        impl BenchSignal {
            /// Every bench signal, in the order of [`BenchSignal::index`].
            pub const ALL: [BenchSignal; BENCH_SIGNAL_COUNT] = [$(BenchSignal::$variant,)+];

            /// The signal's name in signal maps and recordings.
            pub const fn name(self) -> &'static str {
                match self {
                    $( BenchSignal::$variant => $name, )+
                }
            }
        }

        /// The bench signal names, in the order of [`BenchSignal::ALL`] (a map may use any
        /// subset; a name outside this set is refused at load, with its place in the file and
        /// this list).
        pub const BENCH_SIGNALS: [&str; BENCH_SIGNAL_COUNT] = [$($name,)+];
    };
}

/// How many bench signals there are.
pub const BENCH_SIGNAL_COUNT: usize = 26;

bench_signals! {
    /// Measured rear hitch position [fraction of stroke, 0 = fully lowered] (plant to ECU).
    HitchPosition = "hitch_position",
    /// Rear hitch in work [0/1] (plant to ECU).
    HitchInWork = "hitch_in_work",
    /// Rear hitch lower link force (plant to ECU; the plant sends it as not available).
    HitchLowerLinkForce = "hitch_lower_link_force",
    /// Measured draft, both load pins [N] (plant to ECU).
    Draft = "draft_n",
    /// Wheel-based speed [m/s] (plant to ECU).
    WheelSpeed = "wheel_speed_mps",
    /// Wheel-based distance [m] (plant to ECU).
    WheelDistance = "wheel_distance_m",
    /// Wheel-based direction [1 = forward] (plant to ECU).
    WheelDirection = "wheel_direction",
    /// Ground-based speed (radar) [m/s] (plant to ECU).
    GroundSpeed = "ground_speed_mps",
    /// Ground-based distance [m] (plant to ECU).
    GroundDistance = "ground_distance_m",
    /// Ground-based direction [1 = forward] (plant to ECU).
    GroundDirection = "ground_direction",
    /// Machine-selected speed [m/s] (plant to ECU).
    SelectedSpeed = "selected_speed_mps",
    /// Source of the machine-selected speed (plant to ECU).
    SelectedSpeedSource = "selected_speed_source",
    /// Engine speed [rpm] (EEC1, plant to ECU; not available with a prescribed wheel speed).
    EngineSpeed = "engine_speed_rpm",
    /// Left lower-link pin force [N] (plant to ECU).
    DraftLeft = "draft_left_n",
    /// Right lower-link pin force [N] (plant to ECU).
    DraftRight = "draft_right_n",
    /// Lockstep tick sequence number (plant to ECU, 32 bit, wrapping).
    LockstepTick = "lockstep_tick",
    /// Lockstep tick's simulated time [s] (plant to ECU).
    LockstepTime = "lockstep_time_s",
    /// The ECU's acknowledgement of a tick: the sequence number of the tick just answered,
    /// sent right after the command frame (ECU to plant, optional in a map). The plant takes
    /// the answer to tick `k` as complete when the acknowledgement of `k` arrives, so a command
    /// frame already on its way before the ECU saw the tick cannot shift the exchange.
    LockstepAck = "lockstep_ack",
    /// Wheel slip [fraction] (plant to ECU).
    WheelSlip = "wheel_slip",
    /// Traction coefficient mu* (plant to ECU).
    TractionCoefficient = "traction_coefficient",
    /// Implement in soil [0/1] (plant to ECU).
    ImplementInSoil = "implement_in_soil",
    /// Hitch at an end stop [0/1] (plant to ECU).
    HitchAtEndStop = "hitch_at_end_stop",
    /// Wheel spin, traction limited [0/1] (plant to ECU).
    WheelSpin = "wheel_spin",
    /// Plant fault, the solver did not converge [0/1] (plant to ECU).
    PlantFault = "plant_fault",
    /// Rear hitch position command [fraction of stroke] (ECU to plant).
    HitchPositionCommand = "hitch_position_command",
    /// Rear lift valve command [signed flow fraction, -1 ..= 1] (ECU to plant, with the map's
    /// `hitch_command = "valve"`).
    HitchValveCommand = "hitch_valve_command",
}

impl BenchSignal {
    /// The slot of the signal in per-signal tables ([`SignalValues`]): its position in
    /// [`BenchSignal::ALL`].
    pub const fn index(self) -> usize {
        self as usize
    }

    /// The signal of a name, `None` for a name that is not a bench signal.
    pub fn from_name(name: &str) -> Option<BenchSignal> {
        BenchSignal::ALL.into_iter().find(|s| s.name() == name)
    }

    /// The valid names, comma-separated (for error messages).
    pub fn valid_names() -> String {
        BENCH_SIGNALS.join(", ")
    }
}

impl fmt::Display for BenchSignal {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// A name that is not a bench signal.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error(
    "{name:?} is not a bench signal; valid names: {}",
    BenchSignal::valid_names()
)]
pub struct UnknownSignal {
    /// The name given.
    pub name: String,
}

impl std::str::FromStr for BenchSignal {
    type Err = UnknownSignal;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        BenchSignal::from_name(s).ok_or_else(|| UnknownSignal {
            name: s.to_string(),
        })
    }
}

impl<'de> serde::Deserialize<'de> for BenchSignal {
    /// From its name; an unknown name is an error listing the valid ones (in TOML with the
    /// key's line and column).
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let name = <std::borrow::Cow<'de, str> as serde::Deserialize>::deserialize(d)?;
        name.parse().map_err(serde::de::Error::custom)
    }
}

impl serde::Serialize for BenchSignal {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(self.name())
    }
}

/// One optional value per bench signal (SI units; `None` = not available), indexed by
/// [`BenchSignal`]. `Copy`, no allocation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SignalValues([Option<f64>; BENCH_SIGNAL_COUNT]);

impl Default for SignalValues {
    fn default() -> Self {
        SignalValues([None; BENCH_SIGNAL_COUNT])
    }
}

impl SignalValues {
    /// All signals not available.
    pub fn new() -> Self {
        Self::default()
    }
    /// The value of `signal`.
    #[inline]
    pub fn get(&self, signal: BenchSignal) -> Option<f64> {
        self.0.get(signal.index()).copied().flatten()
    }
    /// Sets the value of `signal` (`None` = not available).
    #[inline]
    pub fn set(&mut self, signal: BenchSignal, value: Option<f64>) {
        if let Some(slot) = self.0.get_mut(signal.index()) {
            *slot = value;
        }
    }
    /// With `signal` set to `value`.
    #[must_use]
    pub fn with(mut self, signal: BenchSignal, value: f64) -> Self {
        self.set(signal, Some(value));
        self
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_are_unique_and_round_trip_through_the_slot_order() {
        for (i, s) in BenchSignal::ALL.into_iter().enumerate() {
            assert_eq!(s.index(), i);
            assert_eq!(BENCH_SIGNALS[i], s.name());
            assert_eq!(BenchSignal::from_name(s.name()), Some(s));
            assert_eq!(s.name().parse::<BenchSignal>(), Ok(s));
        }
        let mut names = BENCH_SIGNALS.to_vec();
        names.sort_unstable();
        names.dedup();
        assert_eq!(names.len(), BENCH_SIGNAL_COUNT);
    }

    #[test]
    fn an_unknown_name_is_refused_with_the_valid_names() {
        let e = "draft_newtons"
            .parse::<BenchSignal>()
            .unwrap_err()
            .to_string();
        assert!(
            e.starts_with("\"draft_newtons\" is not a bench signal; valid names: "),
            "{e}"
        );
        for n in BENCH_SIGNALS {
            assert!(e.contains(n), "{n} missing from {e}");
        }
    }

    #[test]
    fn deserialising_a_misspelt_name_gives_line_and_column() {
        #[derive(serde::Deserialize, Debug)]
        struct Doc {
            signal: BenchSignal,
        }
        let ok: Doc = toml::from_str("signal = \"wheel_slip\"").expect("known name");
        assert_eq!(ok.signal, BenchSignal::WheelSlip);
        let e = toml::from_str::<Doc>("\n  signal = \"wheel_slipp\"").unwrap_err();
        let span = e.span().expect("span");
        assert_eq!(span.start, "\n  signal = ".len());
        assert!(
            e.message()
                .contains("\"wheel_slipp\" is not a bench signal"),
            "{e}"
        );
    }

    #[test]
    fn values_are_per_slot() {
        let v = SignalValues::new()
            .with(BenchSignal::Draft, 1.5)
            .with(BenchSignal::HitchValveCommand, -0.5);
        assert_eq!(v.get(BenchSignal::Draft), Some(1.5));
        assert_eq!(v.get(BenchSignal::HitchValveCommand), Some(-0.5));
        assert_eq!(v.get(BenchSignal::HitchPosition), None);
    }
}
