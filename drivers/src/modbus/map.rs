//! The register map of the closed-loop vibration controller.
//!
//! No controller of this class (the Comet COM200 of the paper's Appendix A, or its
//! competitors) exposes an open, standard Modbus profile: each is wired through a gateway or a
//! vendor option with its own table. So this is *our* documented default map, which both the
//! driver ([`crate::modbus::ModbusShaker`]) and the emulator
//! ([`crate::modbus::emulator::ControllerEmulator`]) follow, and which the `[map]` table of
//! the shaker configuration overrides address by address for a real gateway.
//!
//! Floats are IEEE-754 float32 in two consecutive 16-bit registers, the high word first by
//! default (`word_order = "high_first"`; `"low_first"` for gateways that swap words). Each
//! register is big-endian on the wire, as Modbus mandates.
//!
//! | Address | Regs | TOML key                | Type          | Access | Meaning |
//! |---------|------|-------------------------|---------------|--------|---------|
//! | 0–1     | 2    | `gamma_setpoint`        | float32       | R/W    | Gamma setpoint, in units of g (≥ 0) |
//! | 2–3     | 2    | `frequency`             | float32       | R/W    | Drive frequency, Hz (> 0) |
//! | 4–5     | 2    | `ramp_rate`             | float32       | R/W    | Level ramp rate, Gamma/s; 0 = jump to the setpoint |
//! | 6       | 1    | `run = { register = 6 }`| u16 (0/1)     | R/W    | 1 = drive, 0 = stop (or `run = { coil = N }`: coil N) |
//! | 7       | 1    | `heartbeat`             | u16           | R/W    | Counter the driver increments while driving; the controller stops when it has not changed for the watchdog timeout |
//! | 8       | 1    | `watchdog_timeout`      | u16, ms       | R/W    | Watchdog timeout, 10–65535 ms; 0 (off) is refused: the watchdog cannot be switched off over Modbus |
//! | 9       | 1    | `alarm_reset`           | u16           | W      | Writing 1 clears the latched alarms (reads 0) |
//! | 10      | 1    | `status.address`        | bit field     | R      | bit `status.running_bit` (0) running, bit `status.ramping_bit` (1) ramping |
//! | 11      | 1    | `alarms.address`        | bit field     | R      | Latched alarms, see below |
//! | 12–13   | 2    | `measured_level`        | float32       | R      | Level measured by the controller's own accelerometer, Gamma |
//!
//! Alarm bits (register 11), each configurable as `alarms.<name> = bit`:
//!
//! | Bit | TOML key            | Meaning |
//! |-----|---------------------|---------|
//! | 0   | `over_level`        | Measured level above the controller's maximum: it stopped |
//! | 1   | `over_travel`       | Displacement Gamma g / omega² beyond the shaker's stroke: it stopped |
//! | 2   | `amplifier_fault`   | Power amplifier fault (overheating, overcurrent): it stopped |
//! | 3   | `watchdog_expired`  | Heartbeat stale for the watchdog timeout: it stopped |
//!
//! Any alarm stops the shaker and latches; while one is latched the controller refuses
//! `run = 1` (exception 4, server device failure) until `alarm_reset` is written. The
//! read-only registers (status, alarms, measured level) are read from the holding table by
//! default; `readback = "input"` reads them with function 4 for gateways that put them in the
//! input table.

use serde::{Deserialize, Serialize};

/// Float32 word order in a register pair.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum WordOrder {
    /// The register at the lower address holds the high 16 bits (Modbus "big-endian", ABCD).
    #[default]
    HighFirst,
    /// The register at the lower address holds the low 16 bits (CDAB, "word-swapped").
    LowFirst,
}

impl WordOrder {
    /// The two registers of `value`, lower address first.
    pub fn encode(self, value: f32) -> [u16; 2] {
        let bits = value.to_bits();
        let (hi, lo) = ((bits >> 16) as u16, bits as u16);
        match self {
            WordOrder::HighFirst => [hi, lo],
            WordOrder::LowFirst => [lo, hi],
        }
    }

    /// The float held by two registers, lower address first.
    pub fn decode(self, words: [u16; 2]) -> f32 {
        let (hi, lo) = match self {
            WordOrder::HighFirst => (words[0], words[1]),
            WordOrder::LowFirst => (words[1], words[0]),
        };
        f32::from_bits((u32::from(hi) << 16) | u32::from(lo))
    }
}

/// Where the run/stop switch lives.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RunSwitch {
    /// A holding register: 1 = run, 0 = stop (`run = { register = 6 }`).
    Register(u16),
    /// A coil: on = run (`run = { coil = 0 }`).
    Coil(u16),
}

/// Which table the read-only registers are read from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RegisterTable {
    /// Holding registers, function 3.
    #[default]
    Holding,
    /// Input registers, function 4.
    Input,
}

/// The status register and the meaning of its bits.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct StatusBits {
    pub address: u16,
    pub running_bit: u8,
    pub ramping_bit: u8,
}

impl Default for StatusBits {
    fn default() -> Self {
        StatusBits {
            address: 10,
            running_bit: 0,
            ramping_bit: 1,
        }
    }
}

/// A condition that makes the controller stop the shaker and latch.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Alarm {
    OverLevel,
    OverTravel,
    AmplifierFault,
    WatchdogExpired,
}

impl Alarm {
    pub const ALL: [Alarm; 4] = [
        Alarm::OverLevel,
        Alarm::OverTravel,
        Alarm::AmplifierFault,
        Alarm::WatchdogExpired,
    ];

    /// The words [`crate::ShakerStatus::alarms`] carries for it.
    pub fn describe(self) -> &'static str {
        match self {
            Alarm::OverLevel => "over-level",
            Alarm::OverTravel => "over-travel",
            Alarm::AmplifierFault => "amplifier fault",
            Alarm::WatchdogExpired => "watchdog expired",
        }
    }
}

/// The alarm register and the bit of each alarm.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AlarmBits {
    pub address: u16,
    pub over_level: u8,
    pub over_travel: u8,
    pub amplifier_fault: u8,
    pub watchdog_expired: u8,
}

impl Default for AlarmBits {
    fn default() -> Self {
        AlarmBits {
            address: 11,
            over_level: 0,
            over_travel: 1,
            amplifier_fault: 2,
            watchdog_expired: 3,
        }
    }
}

impl AlarmBits {
    /// The bit that signals `alarm`.
    pub fn bit(&self, alarm: Alarm) -> u8 {
        match alarm {
            Alarm::OverLevel => self.over_level,
            Alarm::OverTravel => self.over_travel,
            Alarm::AmplifierFault => self.amplifier_fault,
            Alarm::WatchdogExpired => self.watchdog_expired,
        }
    }

    /// The register value for a set of alarms.
    pub fn encode(&self, alarms: impl IntoIterator<Item = Alarm>) -> u16 {
        alarms
            .into_iter()
            .fold(0, |w, a| w | 1u16 << (self.bit(a) & 15))
    }

    /// The alarms a register value signals, with bits this map does not name reported as
    /// "alarm bit N" so that nothing the controller raises is silently lost.
    pub fn decode(&self, word: u16) -> Vec<String> {
        let mut out = Vec::new();
        let mut known = 0u16;
        for a in Alarm::ALL {
            let mask = 1u16 << (self.bit(a) & 15);
            known |= mask;
            if word & mask != 0 {
                out.push(a.describe().to_owned());
            }
        }
        for bit in 0..16 {
            if word & !known & (1 << bit) != 0 {
                out.push(format!("alarm bit {bit}"));
            }
        }
        out
    }

    /// The named alarms a register value signals.
    pub fn decode_known(&self, word: u16) -> Vec<Alarm> {
        Alarm::ALL
            .into_iter()
            .filter(|&a| word & (1u16 << (self.bit(a) & 15)) != 0)
            .collect()
    }
}

/// The controller's register map (TOML `[shaker.map]`); every key is optional and defaults
/// to the table in the module documentation.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RegisterMap {
    pub gamma_setpoint: u16,
    pub frequency: u16,
    pub ramp_rate: u16,
    pub run: RunSwitch,
    pub heartbeat: u16,
    pub watchdog_timeout: u16,
    pub alarm_reset: u16,
    pub status: StatusBits,
    pub alarms: AlarmBits,
    pub measured_level: u16,
    pub readback: RegisterTable,
    pub word_order: WordOrder,
}

impl Default for RegisterMap {
    fn default() -> Self {
        RegisterMap {
            gamma_setpoint: 0,
            frequency: 2,
            ramp_rate: 4,
            run: RunSwitch::Register(6),
            heartbeat: 7,
            watchdog_timeout: 8,
            alarm_reset: 9,
            status: StatusBits::default(),
            alarms: AlarmBits::default(),
            measured_level: 12,
            readback: RegisterTable::Holding,
            word_order: WordOrder::HighFirst,
        }
    }
}

/// The address space a field lives in.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Space {
    Holding,
    Input,
    Coils,
}

/// One entry of the map: what it is called, where it lives, how wide it is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Field {
    pub name: &'static str,
    pub space: Space,
    pub address: u16,
    pub len: u16,
    pub writable: bool,
}

impl Field {
    /// Whether `address` falls in this field.
    pub fn contains(&self, address: u16) -> bool {
        address >= self.address
            && u32::from(address) < u32::from(self.address) + u32::from(self.len)
    }

    /// "gamma setpoint (holding registers 0-1)", for messages.
    pub fn describe(&self) -> String {
        let space = match self.space {
            Space::Holding => "holding register",
            Space::Input => "input register",
            Space::Coils => "coil",
        };
        if self.len == 1 {
            format!("{} ({space} {})", self.name, self.address)
        } else {
            format!(
                "{} ({space}s {}-{})",
                self.name,
                self.address,
                self.address + self.len - 1
            )
        }
    }
}

/// A map that cannot work: two fields on one register, a bit out of range.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum MapError {
    #[error("register map: {0} and {1} overlap")]
    Overlap(String, String),
    #[error("register map: {name} bit {bit} is not in 0..16")]
    BitOutOfRange { name: &'static str, bit: u8 },
    #[error("register map: {register} uses bit {bit} twice")]
    BitTwice { register: &'static str, bit: u8 },
    #[error("register map: {0} runs past address 65535")]
    PastEnd(String),
}

impl RegisterMap {
    fn readback_space(&self) -> Space {
        match self.readback {
            RegisterTable::Holding => Space::Holding,
            RegisterTable::Input => Space::Input,
        }
    }

    pub fn gamma_setpoint_field(&self) -> Field {
        self.holding("gamma setpoint", self.gamma_setpoint, 2)
    }
    pub fn frequency_field(&self) -> Field {
        self.holding("frequency", self.frequency, 2)
    }
    pub fn ramp_rate_field(&self) -> Field {
        self.holding("ramp rate", self.ramp_rate, 2)
    }
    pub fn run_field(&self) -> Field {
        match self.run {
            RunSwitch::Register(a) => self.holding("run/stop", a, 1),
            RunSwitch::Coil(a) => Field {
                name: "run/stop",
                space: Space::Coils,
                address: a,
                len: 1,
                writable: true,
            },
        }
    }
    pub fn heartbeat_field(&self) -> Field {
        self.holding("heartbeat", self.heartbeat, 1)
    }
    pub fn watchdog_timeout_field(&self) -> Field {
        self.holding("watchdog timeout", self.watchdog_timeout, 1)
    }
    pub fn alarm_reset_field(&self) -> Field {
        self.holding("alarm reset", self.alarm_reset, 1)
    }
    pub fn status_field(&self) -> Field {
        self.read_only("status", self.status.address, 1)
    }
    pub fn alarms_field(&self) -> Field {
        self.read_only("alarms", self.alarms.address, 1)
    }
    pub fn measured_level_field(&self) -> Field {
        self.read_only("measured level", self.measured_level, 2)
    }

    fn holding(&self, name: &'static str, address: u16, len: u16) -> Field {
        Field {
            name,
            space: Space::Holding,
            address,
            len,
            writable: true,
        }
    }

    fn read_only(&self, name: &'static str, address: u16, len: u16) -> Field {
        Field {
            name,
            space: self.readback_space(),
            address,
            len,
            writable: false,
        }
    }

    /// Every field of the map.
    pub fn fields(&self) -> [Field; 10] {
        [
            self.gamma_setpoint_field(),
            self.frequency_field(),
            self.ramp_rate_field(),
            self.run_field(),
            self.heartbeat_field(),
            self.watchdog_timeout_field(),
            self.alarm_reset_field(),
            self.status_field(),
            self.alarms_field(),
            self.measured_level_field(),
        ]
    }

    /// The field at `address` in `space`, to name a register in an error message.
    pub fn field_at(&self, space: Space, address: u16) -> Option<Field> {
        self.fields()
            .into_iter()
            .find(|f| f.space == space && f.contains(address))
    }

    /// Refuses a map whose fields overlap or whose bits are out of range: a mistyped
    /// override must fail at start-up, not write the frequency into the setpoint.
    pub fn validate(&self) -> Result<(), MapError> {
        let fields = self.fields();
        for (i, a) in fields.iter().enumerate() {
            if u32::from(a.address) + u32::from(a.len) > 65536 {
                return Err(MapError::PastEnd(a.describe()));
            }
            for b in &fields[i + 1..] {
                let overlap = a.space == b.space
                    && a.address < b.address.saturating_add(b.len)
                    && b.address < a.address.saturating_add(a.len);
                if overlap {
                    return Err(MapError::Overlap(a.describe(), b.describe()));
                }
            }
        }
        let status = [
            ("status.running_bit", self.status.running_bit),
            ("status.ramping_bit", self.status.ramping_bit),
        ];
        check_bits("status", &status)?;
        let alarms = [
            ("alarms.over_level", self.alarms.over_level),
            ("alarms.over_travel", self.alarms.over_travel),
            ("alarms.amplifier_fault", self.alarms.amplifier_fault),
            ("alarms.watchdog_expired", self.alarms.watchdog_expired),
        ];
        check_bits("alarms", &alarms)
    }
}

fn check_bits(register: &'static str, bits: &[(&'static str, u8)]) -> Result<(), MapError> {
    let mut seen = 0u16;
    for &(name, bit) in bits {
        if bit >= 16 {
            return Err(MapError::BitOutOfRange { name, bit });
        }
        if seen & (1 << bit) != 0 {
            return Err(MapError::BitTwice { register, bit });
        }
        seen |= 1 << bit;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn floats_round_trip_in_both_word_orders() {
        for order in [WordOrder::HighFirst, WordOrder::LowFirst] {
            for v in [0.0f32, 5.0, 180.0, -1.5e-3, f32::MAX] {
                assert_eq!(order.decode(order.encode(v)), v);
            }
        }
        // 5.0 = 0x40A00000: the high word first on the wire by default.
        assert_eq!(WordOrder::HighFirst.encode(5.0), [0x40A0, 0x0000]);
        assert_eq!(WordOrder::LowFirst.encode(5.0), [0x0000, 0x40A0]);
    }

    #[test]
    fn the_default_map_is_the_documented_one_and_valid() {
        let m = RegisterMap::default();
        m.validate().unwrap();
        assert_eq!(m.gamma_setpoint, 0);
        assert_eq!(m.frequency, 2);
        assert_eq!(m.ramp_rate, 4);
        assert_eq!(m.run, RunSwitch::Register(6));
        assert_eq!(m.heartbeat, 7);
        assert_eq!(m.watchdog_timeout, 8);
        assert_eq!(m.alarm_reset, 9);
        assert_eq!(m.status.address, 10);
        assert_eq!(m.alarms.address, 11);
        assert_eq!(m.measured_level, 12);
        let parsed: RegisterMap = toml::from_str("").unwrap();
        assert_eq!(parsed, m);
    }

    #[test]
    fn overrides_parse_and_unknown_keys_are_refused() {
        let m: RegisterMap = toml::from_str(
            "gamma_setpoint = 100\nrun = { coil = 3 }\nword_order = \"low_first\"\n\
             readback = \"input\"\n[alarms]\nwatchdog_expired = 7\n",
        )
        .unwrap();
        assert_eq!(m.gamma_setpoint, 100);
        assert_eq!(m.run, RunSwitch::Coil(3));
        assert_eq!(m.word_order, WordOrder::LowFirst);
        assert_eq!(m.readback, RegisterTable::Input);
        assert_eq!(m.alarms.watchdog_expired, 7);
        assert_eq!(m.alarms.over_level, 0);
        m.validate().unwrap();
        assert!(toml::from_str::<RegisterMap>("gama_setpoint = 1").is_err());
        assert!(toml::from_str::<RegisterMap>("[status]\nrun_bit = 1").is_err());
    }

    #[test]
    fn overlapping_fields_and_bad_bits_are_refused() {
        let m = RegisterMap {
            frequency: 1,
            ..RegisterMap::default()
        };
        let e = m.validate().unwrap_err();
        assert!(e.to_string().contains("gamma setpoint"), "{e}");
        assert!(e.to_string().contains("frequency"), "{e}");
        let mut m = RegisterMap::default();
        m.alarms.over_travel = 0;
        assert!(matches!(m.validate(), Err(MapError::BitTwice { .. })));
        let mut m = RegisterMap::default();
        m.status.ramping_bit = 16;
        assert!(matches!(m.validate(), Err(MapError::BitOutOfRange { .. })));
        // Read-only fields in the input table may share addresses with holding registers.
        let m = RegisterMap {
            readback: RegisterTable::Input,
            measured_level: 0,
            ..RegisterMap::default()
        };
        m.validate().unwrap();
    }

    #[test]
    fn alarm_bits_decode_named_and_unnamed() {
        let a = AlarmBits::default();
        let w = a.encode([Alarm::WatchdogExpired, Alarm::OverLevel]);
        assert_eq!(w, 0b1001);
        assert_eq!(a.decode(w), vec!["over-level", "watchdog expired"]);
        assert_eq!(a.decode(1 << 9), vec!["alarm bit 9"]);
        assert_eq!(
            a.decode_known(w),
            vec![Alarm::OverLevel, Alarm::WatchdogExpired]
        );
    }
}
