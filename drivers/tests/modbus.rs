//! The Modbus drivers against the protocol emulators, over real sockets on 127.0.0.1 (and an
//! in-memory pipe for RTU). Every test is bounded by `tokio::time::timeout`; waits for a state
//! poll for it under a deadline instead of sleeping a fixed time.

use kovacs_drivers::modbus::emulator::{
    AnalogSource, ControllerEmulator, ControllerEmulatorConfig, DaqEmulator, DaqEmulatorConfig,
    IdealShaker, IdealShakerProbe, Settling, ShakerBackend, ShakerCall, Sine, SineSource,
    T7_LSB_10V,
};
use kovacs_drivers::modbus::serial::bridge;
use kovacs_drivers::modbus::{
    Alarm, AxisCalibration, ChannelOperator, LabJackAccelerometer, LabJackConfig, ManualShaker,
    ManualShakerConfig, ModbusShaker, ModbusShakerConfig, ModbusShakerLimits, OperatorRequest,
    RegisterMap, RegisterTable, RunSwitch, SensitivityUnit,
};
use kovacs_drivers::retry::Backoff;
use kovacs_drivers::{Accelerometer, Drive, ErrorKind, G0, Gamma, Hertz, Shaker};
use std::future::Future;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;
use tokio::time::timeout;
use tokio_modbus::{ExceptionCode, Request};

const BOUND: Duration = Duration::from_secs(5);

async fn bounded<T>(f: impl Future<Output = T>) -> T {
    timeout(BOUND, f).await.expect("test exceeded its bound")
}

/// Polls `cond` every few milliseconds until it holds, failing after `within`.
async fn eventually(what: &str, within: Duration, mut cond: impl FnMut() -> bool) {
    let polling = async {
        while !cond() {
            tokio::time::sleep(Duration::from_millis(2)).await;
        }
    };
    timeout(within, polling)
        .await
        .unwrap_or_else(|_| panic!("{what}: not within {within:?}"));
}

fn drive(gamma: f64, frequency: f64) -> Drive {
    Drive {
        frequency: Hertz::new(frequency).unwrap(),
        gamma: Gamma::new(gamma).unwrap(),
    }
}

fn limits() -> ModbusShakerLimits {
    ModbusShakerLimits {
        max_gamma: Gamma::new(8.0).unwrap(),
        min_frequency: Hertz::new(5.0).unwrap(),
        max_frequency: Hertz::new(1000.0).unwrap(),
        max_step: None,
        max_ramp_rate: Some(100.0),
    }
}

/// Quick timing: a lost link shows within a fraction of a second.
fn config() -> ModbusShakerConfig {
    let mut c = ModbusShakerConfig::new(limits());
    c.heartbeat_interval = Duration::from_millis(30);
    c.watchdog_timeout = Duration::from_millis(150);
    c.request_timeout = Duration::from_millis(100);
    c.backoff = Backoff {
        attempts: 3,
        initial: Duration::from_millis(5),
        max: Duration::from_millis(20),
    };
    c
}

async fn emulator() -> (ControllerEmulator<IdealShaker>, IdealShakerProbe) {
    emulator_with(ShakerBackend::new, ControllerEmulatorConfig::default()).await
}

async fn emulator_with(
    backend: impl FnOnce(IdealShaker) -> ShakerBackend<IdealShaker>,
    config: ControllerEmulatorConfig,
) -> (ControllerEmulator<IdealShaker>, IdealShakerProbe) {
    let (shaker, probe) = IdealShaker::new();
    let emu = ControllerEmulator::start(backend(shaker), config)
        .await
        .unwrap();
    (emu, probe)
}

#[tokio::test]
async fn every_command_of_the_map_reaches_the_controller() {
    bounded(async {
        let (emu, probe) = emulator().await;
        let mut c = config();
        c.ramp_rate = 0.0;
        let mut shaker = ModbusShaker::connect_tcp(emu.address(), c).await.unwrap();
        // Connecting writes the watchdog timeout and the ramp rate, nothing else.
        let s = emu.snapshot();
        assert_eq!(s.watchdog_timeout, Duration::from_millis(150));
        assert!(!s.running);
        assert!(probe.calls().is_empty());

        let t = shaker.set_drive(drive(5.0, 180.0)).await.unwrap();
        assert!(t.secs() >= 0.0);
        assert_eq!(probe.drive(), Some(drive(5.0, 180.0)));
        let s = emu.snapshot();
        assert!(s.running);
        assert_eq!((s.setpoint, s.frequency, s.level), (5.0, 180.0, 5.0));

        let st = shaker.status().await.unwrap();
        assert!(st.running);
        assert!(!st.ramping);
        assert_eq!(st.setpoint, Some(drive(5.0, 180.0)));
        assert!(st.alarms.is_empty());
        assert_eq!(shaker.measured_level().await.unwrap().value(), 5.0);
        assert!(shaker.alarms().await.unwrap().is_empty());

        // A level change while driven: one write of setpoint and frequency, then run = 1.
        emu.wire().clear_log();
        shaker.set_drive(drive(3.15, 180.0)).await.unwrap();
        // The registers hold float32: 3.15 arrives as the nearest f32.
        let d = probe.drive().unwrap();
        assert_eq!(d.gamma.value(), f64::from(3.15f32));
        assert_eq!(d.frequency.value(), 180.0);
        let writes = emu.wire().writes();
        assert_eq!(writes.len(), 2, "{writes:?}");
        assert!(matches!(&writes[0], Request::WriteMultipleRegisters(0, w) if w.len() == 4));
        assert_eq!(writes[1], Request::WriteSingleRegister(6, 1));

        shaker.stop().await.unwrap();
        assert_eq!(probe.drive(), None);
        let s = emu.snapshot();
        assert!(!s.running);
        assert_eq!(s.setpoint, 0.0);
        let st = shaker.status().await.unwrap();
        assert!(!st.running);
        assert_eq!(st.setpoint, None);
    })
    .await;
}

#[tokio::test]
async fn the_emulated_controller_ramps_at_the_ramp_rate() {
    bounded(async {
        let (emu, probe) = emulator().await;
        let mut shaker = ModbusShaker::connect_tcp(emu.address(), config())
            .await
            .unwrap();
        shaker.set_ramp_rate(50.0).await.unwrap();
        assert_eq!(emu.snapshot().ramp_rate, 50.0);
        let e = shaker.set_ramp_rate(150.0).await.unwrap_err();
        assert_eq!(e.kind, ErrorKind::OutOfRange);
        assert!(e.message.contains("ramp rate"), "{e}");

        let started = tokio::time::Instant::now();
        shaker.set_drive(drive(5.0, 180.0)).await.unwrap();
        // It starts from rest and climbs at 50 Gamma/s: 0.1 s to Gamma 5.
        assert!(shaker.status().await.unwrap().ramping);
        eventually("ramp to 5", Duration::from_secs(2), || {
            emu.snapshot().level == 5.0
        })
        .await;
        assert!(
            started.elapsed() >= Duration::from_millis(90),
            "{:?}",
            started.elapsed()
        );
        assert!(!shaker.status().await.unwrap().ramping);
        assert_eq!(probe.drive(), Some(drive(5.0, 180.0)));
        let steps = probe.calls().len();
        assert!(
            steps > 3,
            "the backend saw the ramp in steps, got {steps} calls"
        );
        shaker.stop().await.unwrap();
    })
    .await;
}

#[tokio::test]
async fn a_run_switch_on_a_coil_and_swapped_words_work_alike() {
    bounded(async {
        let map = RegisterMap {
            run: RunSwitch::Coil(3),
            word_order: kovacs_drivers::modbus::WordOrder::LowFirst,
            readback: RegisterTable::Input,
            ..RegisterMap::default()
        };
        let (emu, probe) = emulator_with(
            ShakerBackend::new,
            ControllerEmulatorConfig {
                map,
                ..ControllerEmulatorConfig::default()
            },
        )
        .await;
        let mut c = config();
        c.map = map;
        let mut shaker = ModbusShaker::connect_tcp(emu.address(), c).await.unwrap();
        shaker.set_drive(drive(4.0, 200.0)).await.unwrap();
        assert_eq!(probe.drive(), Some(drive(4.0, 200.0)));
        assert!(
            emu.wire()
                .writes()
                .contains(&Request::WriteSingleCoil(3, true))
        );
        assert_eq!(
            shaker.status().await.unwrap().setpoint,
            Some(drive(4.0, 200.0))
        );
        assert!(
            emu.wire()
                .seen()
                .iter()
                .any(|s| matches!(s.request, Request::ReadInputRegisters(..)))
        );
        shaker.stop().await.unwrap();
        assert_eq!(probe.drive(), None);
    })
    .await;
}

#[tokio::test]
async fn the_measured_level_comes_from_the_backend_source() {
    bounded(async {
        let (emu, _probe) = emulator_with(
            |s| ShakerBackend::new(s).with_measured_level(Arc::new(|| 4.93)),
            ControllerEmulatorConfig::default(),
        )
        .await;
        let mut shaker = ModbusShaker::connect_tcp(emu.address(), config())
            .await
            .unwrap();
        let level = shaker.measured_level().await.unwrap().value();
        assert!((level - 4.93).abs() < 1e-6, "{level}");
    })
    .await;
}

#[tokio::test]
async fn alarms_stop_the_shaker_are_reported_and_block_driving_until_cleared() {
    bounded(async {
        let (emu, probe) = emulator().await;
        let mut shaker = ModbusShaker::connect_tcp(emu.address(), config())
            .await
            .unwrap();
        shaker.set_drive(drive(5.0, 180.0)).await.unwrap();
        emu.raise_alarm(Alarm::AmplifierFault).await;
        assert_eq!(probe.drive(), None);
        let st = shaker.status().await.unwrap();
        assert!(!st.running);
        assert_eq!(st.alarms, vec!["amplifier fault"]);

        let e = shaker.set_drive(drive(5.0, 180.0)).await.unwrap_err();
        assert_eq!(e.kind, ErrorKind::Rejected);
        assert!(e.message.contains("amplifier fault"), "{e}");
        assert!(e.message.contains("exception 0x04"), "{e}");
        assert_eq!(probe.drive(), None);

        shaker.clear_alarms().await.unwrap();
        assert!(shaker.status().await.unwrap().alarms.is_empty());
        shaker.set_drive(drive(5.0, 180.0)).await.unwrap();
        assert_eq!(probe.drive(), Some(drive(5.0, 180.0)));
        shaker.stop().await.unwrap();
    })
    .await;
}

#[tokio::test]
async fn over_travel_and_over_level_trip_the_controller() {
    bounded(async {
        // 2 Gamma at 5 Hz is a 20 mm displacement: beyond the 8.8 mm stroke.
        let (emu, probe) = emulator().await;
        let mut shaker = ModbusShaker::connect_tcp(emu.address(), config())
            .await
            .unwrap();
        let e = shaker.set_drive(drive(2.0, 5.0)).await.unwrap_err();
        assert_eq!(e.kind, ErrorKind::Rejected);
        assert!(e.message.contains("over-travel"), "{e}");
        assert_eq!(probe.drive(), None);
        assert_eq!(emu.snapshot().alarms, vec![Alarm::OverTravel]);

        // A measured level beyond the controller's maximum trips over-level.
        let (emu, probe) = emulator_with(
            |s| ShakerBackend::new(s).with_measured_level(Arc::new(|| 30.0)),
            ControllerEmulatorConfig::default(),
        )
        .await;
        let mut shaker = ModbusShaker::connect_tcp(emu.address(), config())
            .await
            .unwrap();
        shaker.set_drive(drive(5.0, 180.0)).await.unwrap();
        eventually("over-level trip", Duration::from_secs(1), || {
            !emu.snapshot().running
        })
        .await;
        assert_eq!(emu.snapshot().alarms, vec![Alarm::OverLevel]);
        assert_eq!(probe.drive(), None);
        assert_eq!(shaker.status().await.unwrap().alarms, vec!["over-level"]);
    })
    .await;
}

#[tokio::test]
async fn limits_are_refused_before_anything_is_written() {
    bounded(async {
        let (emu, probe) = emulator().await;
        let mut c = config();
        c.limits.max_step = Some(Gamma::new(2.0).unwrap());
        let mut shaker = ModbusShaker::connect_tcp(emu.address(), c).await.unwrap();
        emu.wire().clear_log();

        let e = shaker.set_drive(drive(9.0, 180.0)).await.unwrap_err();
        assert_eq!(e.kind, ErrorKind::OutOfRange);
        assert!(e.message.contains("Gamma 9"), "{e}");
        let e = shaker.set_drive(drive(1.0, 2000.0)).await.unwrap_err();
        assert_eq!(e.kind, ErrorKind::OutOfRange);
        assert!(e.message.contains("frequency 2000"), "{e}");
        // From rest, a jump to 3 is a step of 3 > 2.
        let e = shaker.set_drive(drive(3.0, 180.0)).await.unwrap_err();
        assert_eq!(e.kind, ErrorKind::OutOfRange);
        assert!(e.message.contains("step"), "{e}");

        assert!(emu.wire().seen().is_empty(), "{:?}", emu.wire().seen());
        assert!(probe.calls().is_empty());

        // Within the step it goes, and the next step counts from there.
        shaker.set_drive(drive(2.0, 180.0)).await.unwrap();
        shaker.set_drive(drive(3.5, 180.0)).await.unwrap();
        emu.wire().clear_log();
        let e = shaker.set_drive(drive(6.0, 180.0)).await.unwrap_err();
        assert!(e.message.contains("step"), "{e}");
        // Only heartbeats (register 7) may have been written meanwhile.
        let writes_after: Vec<_> = emu
            .wire()
            .writes()
            .into_iter()
            .filter(|w| !matches!(w, Request::WriteSingleRegister(7, _)))
            .collect();
        assert!(writes_after.is_empty(), "{writes_after:?}");
        assert_eq!(probe.drive(), Some(drive(3.5, 180.0)));
        shaker.stop().await.unwrap();
    })
    .await;
}

#[tokio::test]
async fn the_heartbeat_keeps_it_driven_and_the_watchdog_stops_it_when_the_link_is_cut() {
    bounded(async {
        let (emu, probe) = emulator().await;
        let mut shaker = ModbusShaker::connect_tcp(emu.address(), config())
            .await
            .unwrap();
        shaker.set_drive(drive(5.0, 180.0)).await.unwrap();
        let beat0 = emu.snapshot().heartbeat;
        // Three watchdog timeouts with nothing but the heartbeat talking.
        tokio::time::sleep(Duration::from_millis(450)).await;
        let s = emu.snapshot();
        assert!(s.running, "the heartbeat did not keep it driven: {s:?}");
        assert!(s.alarms.is_empty());
        assert!(
            s.heartbeat.wrapping_sub(beat0) >= 5,
            "{} -> {}",
            beat0,
            s.heartbeat
        );

        // The link is lost: the controller's watchdog stops the shaker on its own.
        let lost = tokio::time::Instant::now();
        emu.wire().set_link_down(true);
        eventually("watchdog stop", Duration::from_secs(1), || {
            !emu.snapshot().running
        })
        .await;
        assert!(
            lost.elapsed() < Duration::from_millis(400),
            "{:?}",
            lost.elapsed()
        );
        assert_eq!(emu.snapshot().alarms, vec![Alarm::WatchdogExpired]);
        assert_eq!(
            probe.drive(),
            None,
            "a shaker was left driven after the link was lost"
        );

        // The driver cannot reach it to stop: Disconnected, promptly.
        let e = shaker.stop().await.unwrap_err();
        assert_eq!(e.kind, ErrorKind::Disconnected);
        assert!(e.message.contains("watchdog"), "{e}");

        // Back up, the driver sees why it stopped.
        emu.wire().set_link_down(false);
        let st = shaker.status().await.unwrap();
        assert!(!st.running);
        assert_eq!(st.alarms, vec!["watchdog expired"]);
    })
    .await;
}

#[tokio::test]
async fn a_driver_dropped_while_driving_leaves_the_shaker_to_the_watchdog() {
    bounded(async {
        let (emu, probe) = emulator().await;
        let mut shaker = ModbusShaker::connect_tcp(emu.address(), config())
            .await
            .unwrap();
        shaker.set_drive(drive(5.0, 180.0)).await.unwrap();
        drop(shaker);
        eventually("watchdog stop", Duration::from_secs(1), || {
            !emu.snapshot().running
        })
        .await;
        assert_eq!(emu.snapshot().alarms, vec![Alarm::WatchdogExpired]);
        assert_eq!(probe.drive(), None);
    })
    .await;
}

#[tokio::test]
async fn a_stalled_heartbeat_trips_the_watchdog_and_the_driver_notices() {
    bounded(async {
        let (emu, probe) = emulator().await;
        let mut shaker = ModbusShaker::connect_tcp(emu.address(), config())
            .await
            .unwrap();
        shaker.set_drive(drive(5.0, 180.0)).await.unwrap();
        emu.freeze_heartbeat(true);
        eventually("watchdog stop", Duration::from_secs(1), || {
            !emu.snapshot().running
        })
        .await;
        assert_eq!(probe.drive(), None);
        let st = shaker.status().await.unwrap();
        assert!(!st.running);
        assert_eq!(st.alarms, vec!["watchdog expired"]);
        // The driver has ceased its heartbeat: no more beats arrive.
        emu.wire().clear_log();
        tokio::time::sleep(Duration::from_millis(100)).await;
        assert!(
            !emu.wire()
                .seen()
                .iter()
                .any(|s| matches!(s.request, Request::WriteSingleRegister(7, _))),
            "heartbeats after the driver saw the stop"
        );
        let e = shaker.set_drive(drive(5.0, 180.0)).await.unwrap_err();
        assert!(e.message.contains("watchdog expired"), "{e}");
        shaker.stop().await.unwrap();
    })
    .await;
}

#[tokio::test]
async fn modbus_exceptions_are_rejections_naming_the_exception() {
    bounded(async {
        let (emu, probe) = emulator().await;
        let mut shaker = ModbusShaker::connect_tcp(emu.address(), config())
            .await
            .unwrap();

        emu.wire().set_exception(0, ExceptionCode::IllegalDataValue);
        emu.wire().clear_log();
        let e = shaker.set_drive(drive(5.0, 180.0)).await.unwrap_err();
        assert_eq!(e.kind, ErrorKind::Rejected);
        assert!(
            e.message.contains("exception 0x03 illegal data value"),
            "{e}"
        );
        assert!(e.message.contains("gamma setpoint"), "{e}");
        assert_eq!(probe.drive(), None);
        let tries = emu
            .wire()
            .writes()
            .iter()
            .filter(|w| matches!(w, Request::WriteMultipleRegisters(0, _)))
            .count();
        assert_eq!(tries, 1, "a refusal is not retried");

        emu.wire().clear_exceptions();
        emu.wire()
            .set_exception(10, ExceptionCode::IllegalDataAddress);
        let e = shaker.status().await.unwrap_err();
        assert_eq!(e.kind, ErrorKind::Rejected);
        assert!(e.message.contains("illegal data address"), "{e}");

        emu.wire().clear_exceptions();
        emu.wire().set_exception(12, ExceptionCode::IllegalFunction);
        let e = shaker.measured_level().await.unwrap_err();
        assert!(e.message.contains("exception 0x01 illegal function"), "{e}");
        assert!(e.message.contains("measured level"), "{e}");

        // The emulator's own validation: a register this map does not have.
        emu.wire().clear_exceptions();
        let mut c = config();
        c.map.measured_level = 40;
        let mut other = ModbusShaker::connect_tcp(emu.address(), c).await.unwrap();
        let e = other.measured_level().await.unwrap_err();
        assert!(e.message.contains("illegal data address"), "{e}");
    })
    .await;
}

#[tokio::test]
async fn a_reply_that_never_comes_is_a_timeout_in_bounded_time() {
    bounded(async {
        let (emu, _probe) = emulator().await;
        let mut shaker = ModbusShaker::connect_tcp(emu.address(), config())
            .await
            .unwrap();
        emu.wire().set_silent(true);
        let asked = tokio::time::Instant::now();
        let e = shaker.status().await.unwrap_err();
        assert_eq!(e.kind, ErrorKind::Timeout);
        assert!(e.message.contains("no reply"), "{e}");
        // 3 tries of 100 ms plus backoff and reconnects.
        assert!(
            asked.elapsed() < Duration::from_millis(800),
            "{:?}",
            asked.elapsed()
        );

        // One lost reply is absorbed by the retry, on a fresh connection.
        emu.wire().set_silent(false);
        let connections = emu.wire().connections_accepted();
        emu.wire().drop_next(1);
        shaker.status().await.unwrap();
        assert!(emu.wire().connections_accepted() > connections);
    })
    .await;
}

#[tokio::test]
async fn the_driver_reconnects_after_a_dropped_connection() {
    bounded(async {
        let (emu, probe) = emulator().await;
        let mut shaker = ModbusShaker::connect_tcp(emu.address(), config())
            .await
            .unwrap();
        assert_eq!(emu.wire().connections_accepted(), 1);
        emu.wire().cut_connections();
        shaker.set_drive(drive(5.0, 180.0)).await.unwrap();
        assert_eq!(probe.drive(), Some(drive(5.0, 180.0)));
        assert_eq!(emu.wire().connections_accepted(), 2);
        emu.wire().cut_connections();
        assert!(shaker.status().await.unwrap().running);
        shaker.stop().await.unwrap();
        assert_eq!(probe.drive(), None);

        // Refused connections exhaust the retries: Disconnected.
        emu.wire().set_refuse_connections(true);
        emu.wire().cut_connections();
        let e = shaker.status().await.unwrap_err();
        assert_eq!(e.kind, ErrorKind::Disconnected);
    })
    .await;
}

#[tokio::test]
async fn stop_is_idempotent() {
    bounded(async {
        let (emu, probe) = emulator().await;
        let mut shaker = ModbusShaker::connect_tcp(emu.address(), config())
            .await
            .unwrap();
        shaker.stop().await.unwrap();
        shaker.set_drive(drive(5.0, 180.0)).await.unwrap();
        shaker.stop().await.unwrap();
        shaker.stop().await.unwrap();
        assert_eq!(probe.drive(), None);
        assert!(!emu.snapshot().running);
        // run = 0 first, then the setpoint 0, each time.
        let stops: Vec<_> = emu
            .wire()
            .writes()
            .into_iter()
            .filter(|w| {
                matches!(
                    w,
                    Request::WriteSingleRegister(6, 0) | Request::WriteMultipleRegisters(0, _)
                )
            })
            .collect();
        assert!(
            matches!(stops.last(), Some(Request::WriteMultipleRegisters(0, w)) if w[..] == [0, 0])
        );
        assert_eq!(
            probe
                .calls()
                .iter()
                .filter(|c| **c == ShakerCall::Stop)
                .count(),
            3
        );
    })
    .await;
}

/// A confirmed run = 0 is a stop, even when the setpoint cannot be zeroed after it; a
/// refused run = 0 is not, and says that the shaker's state is unknown.
#[tokio::test]
async fn a_stop_is_run_0_confirmed_and_nothing_else() {
    bounded(async {
        let (emu, _probe) = emulator().await;
        let mut shaker = ModbusShaker::connect_tcp(emu.address(), config())
            .await
            .unwrap();
        shaker.set_drive(drive(5.0, 180.0)).await.unwrap();
        emu.wire()
            .set_exception(0, ExceptionCode::ServerDeviceFailure);
        shaker.stop().await.unwrap();
        assert!(!emu.snapshot().running);
        emu.wire().clear_exceptions();

        shaker.set_drive(drive(5.0, 180.0)).await.unwrap();
        emu.wire()
            .set_exception(6, ExceptionCode::ServerDeviceFailure);
        let e = shaker.stop().await.unwrap_err();
        assert_eq!(e.kind, ErrorKind::Rejected, "{e}");
        assert!(e.message.starts_with("shaker state unknown"), "{e}");
        assert!(emu.snapshot().running, "the refused stop had no effect");
    })
    .await;
}

#[tokio::test]
async fn rtu_over_an_in_memory_pipe() {
    bounded(async {
        let (emu, probe) = emulator().await;
        let (client, server) = tokio::io::duplex(512);
        emu.serve_rtu(server);
        let mut shaker = ModbusShaker::attach_rtu(client, config()).await.unwrap();
        shaker.set_drive(drive(5.0, 180.0)).await.unwrap();
        assert_eq!(probe.drive(), Some(drive(5.0, 180.0)));
        let st = shaker.status().await.unwrap();
        assert_eq!(st.setpoint, Some(drive(5.0, 180.0)));
        emu.wire()
            .set_exception(12, ExceptionCode::IllegalDataAddress);
        let e = shaker.measured_level().await.unwrap_err();
        assert_eq!(e.kind, ErrorKind::Rejected);
        assert!(e.message.contains("rtu"), "{e}");
        shaker.stop().await.unwrap();
        assert_eq!(probe.drive(), None);
    })
    .await;
}

#[tokio::test]
async fn rtu_over_a_serial_line_through_the_blocking_bridge() {
    use serialport::SerialPort;
    bounded(async {
        let (emu, probe) = emulator().await;
        // A pseudo-terminal pair stands in for the RS-485 line and its two ends.
        let (mut master, mut slave) = serialport::TTYPort::pair().expect("a pseudo-terminal pair");
        master.set_timeout(Duration::from_millis(20)).unwrap();
        slave.set_timeout(Duration::from_millis(20)).unwrap();
        let line_end = bridge(slave.try_clone_native().unwrap(), slave).unwrap();
        emu.serve_rtu(line_end);
        let client = bridge(master.try_clone_native().unwrap(), master).unwrap();
        let mut shaker = ModbusShaker::attach_rtu(client, config()).await.unwrap();
        shaker.set_drive(drive(5.0, 180.0)).await.unwrap();
        assert_eq!(probe.drive(), Some(drive(5.0, 180.0)));
        assert!(shaker.status().await.unwrap().running);
        shaker.stop().await.unwrap();
        assert_eq!(probe.drive(), None);
    })
    .await;
}

/// Volts on AIN0-2 for a plate at `gamma` with an off-axis horizontal `x_g` at 180 Hz.
fn plate_source(volts_per_g: f64, gamma: f64, x_g: f64) -> SineSource {
    let sine = |g: f64, phase: f64| Sine {
        amplitude: volts_per_g * g,
        frequency: 180.0,
        phase,
        offset: 0.0,
    };
    SineSource::new()
        .channel(0, sine(gamma, 0.3))
        .channel(1, sine(x_g, 1.9))
        .channel(
            2,
            Sine {
                offset: 0.002,
                ..sine(0.0, 0.0)
            },
        )
}

async fn check_fit(cal: impl Fn(u16) -> AxisCalibration, function: RegisterTable) {
    let volts_per_g = cal(0).volts_per_g();
    let source = Arc::new(plate_source(volts_per_g, 5.0, 0.05));
    let daq = DaqEmulator::start(source, DaqEmulatorConfig::default())
        .await
        .unwrap();
    let mut config = LabJackConfig::new(cal(0), cal(1), cal(2));
    config.function = function;
    let mut accel = LabJackAccelerometer::connect_tcp(daq.address(), config)
        .await
        .unwrap();
    let nu = Hertz::new(180.0).unwrap();
    let r = accel.read(nu, 20).await.unwrap();
    let rel = |got: f64, want: f64| (got - want).abs() / want;
    assert!(
        rel(r.gamma.value(), 5.0) < 0.005,
        "Gamma {}",
        r.gamma.value()
    );
    assert!(rel(r.horizontal[0], 0.05) < 0.005, "x {}", r.horizontal[0]);
    assert!(r.horizontal[1] < 0.001, "y {}", r.horizontal[1]);
    let used = match function {
        RegisterTable::Input => daq
            .wire()
            .seen()
            .iter()
            .all(|s| matches!(s.request, Request::ReadInputRegisters(0, 6))),
        RegisterTable::Holding => daq
            .wire()
            .seen()
            .iter()
            .all(|s| matches!(s.request, Request::ReadHoldingRegisters(0, 6))),
    };
    assert!(used, "one read of AIN0-2 per sample");
    assert!(daq.wire().requests_received() >= 16);
}

#[tokio::test]
async fn the_daq_fit_recovers_a_known_amplitude_in_mv_per_g() {
    bounded(check_fit(
        |ch| AxisCalibration::mv_per_g(ch, 10.0),
        RegisterTable::Input,
    ))
    .await;
}

#[tokio::test]
async fn the_daq_fit_recovers_a_known_amplitude_in_mv_per_m_s2() {
    let cal = |ch| AxisCalibration {
        channel: ch,
        sensitivity: 1.02,
        sensitivity_unit: SensitivityUnit::MillivoltsPerMetrePerSecondSquared,
        offset_v: 0.0,
    };
    assert!((cal(0).volts_per_g() - 1.02e-3 * G0).abs() < 1e-15);
    bounded(check_fit(cal, RegisterTable::Holding)).await;
}

#[tokio::test]
async fn the_daq_refuses_too_few_samples_and_times_out_on_silence() {
    bounded(async {
        let source = Arc::new(plate_source(0.01, 5.0, 0.0));
        let daq = DaqEmulator::start(source, DaqEmulatorConfig::default())
            .await
            .unwrap();
        let cal = |ch| AxisCalibration::mv_per_g(ch, 10.0);
        let mut config = LabJackConfig::new(cal(0), cal(1), cal(2));
        // 20 cycles at 180 Hz are 111 ms: three samples 40 ms apart.
        config.sample_interval = Duration::from_millis(40);
        config.backoff = Backoff::NONE;
        config.max_windows = 1;
        let mut accel = LabJackAccelerometer::connect_tcp(daq.address(), config.clone())
            .await
            .unwrap();
        let nu = Hertz::new(180.0).unwrap();
        let e = accel.read(nu, 20).await.unwrap_err();
        assert_eq!(e.kind, ErrorKind::Protocol);
        assert!(e.message.contains("samples"), "{e}");
        // Eight windows hold the 16 samples a fit needs: the read goes on until it has them.
        config.max_windows = 8;
        let mut patient = LabJackAccelerometer::connect_tcp(daq.address(), config)
            .await
            .unwrap();
        let before = daq.wire().requests_received();
        let r = patient.read_fitted(nu, 20).await.unwrap();
        assert!(r.samples >= 16, "{r:?}");
        assert!((r.reading.gamma.value() / 5.0 - 1.0).abs() < 0.01, "{r:?}");
        let taken = daq.wire().requests_received() - before;
        assert!(taken <= 8 * 111 / 40 + 2, "{taken} samples for 16 usable");
        assert_eq!(
            accel.read(nu, 0).await.unwrap_err().kind,
            ErrorKind::OutOfRange
        );

        daq.wire().set_silent(true);
        let e = accel.read(nu, 5).await.unwrap_err();
        assert_eq!(e.kind, ErrorKind::Timeout);
        daq.wire().set_silent(false);
        let g = accel.sample().await.unwrap();
        assert!(
            g[0].abs() <= 5.0 + 1e-3 && (g[2] - 0.2).abs() < 1e-6,
            "{g:?}"
        );
    })
    .await;
}

/// The plate of a manual rig: the level the operator has set, seen by the DAQ emulator.
struct HandSetPlate {
    gamma_micro: AtomicU64,
    source: SineSource,
}

impl AnalogSource for HandSetPlate {
    fn volts(&self, channel: u16) -> f64 {
        let gamma = self.gamma_micro.load(Ordering::SeqCst) as f64 * 1e-6;
        // The source's unit sine on AIN0, scaled by 10 mV/g.
        if channel == 0 {
            0.01 * gamma * self.source.volts(0)
        } else {
            0.0
        }
    }
}

#[tokio::test]
async fn the_manual_shaker_confirms_through_the_daq_and_times_out_clearly() {
    bounded(async {
        let plate = Arc::new(HandSetPlate {
            gamma_micro: AtomicU64::new(0),
            source: SineSource::new().channel(
                0,
                Sine {
                    amplitude: 1.0,
                    frequency: 180.0,
                    phase: 0.0,
                    offset: 0.0,
                },
            ),
        });
        let daq = DaqEmulator::start(plate.clone(), DaqEmulatorConfig::default())
            .await
            .unwrap();
        let cal = |ch| AxisCalibration::mv_per_g(ch, 10.0);
        let accel_config = LabJackConfig::new(cal(0), cal(1), cal(2));
        let (tx, mut rx) = tokio::sync::mpsc::channel(4);
        // The operator turns the knob when asked, but ignores a request for Gamma 7.
        let hand = plate.clone();
        tokio::spawn(async move {
            while let Some(request) = rx.recv().await {
                let level = match request {
                    OperatorRequest::Set(d) if d.gamma.value() == 7.0 => continue,
                    OperatorRequest::Set(d) => d.gamma.value(),
                    OperatorRequest::Stop => 0.0,
                };
                hand.gamma_micro
                    .store((level * 1e6) as u64, Ordering::SeqCst);
            }
        });
        let mut config = ManualShakerConfig::new(limits().shaker_limits());
        config.cycles = 10;
        config.confirm_timeout = Duration::from_secs(2);
        let accel = LabJackAccelerometer::connect_tcp(daq.address(), accel_config.clone())
            .await
            .unwrap();
        let mut shaker = ManualShaker::new(ChannelOperator(tx.clone()), accel, config.clone());
        shaker.set_drive(drive(5.0, 180.0)).await.unwrap();
        assert!(shaker.status().await.unwrap().running);

        config.confirm_timeout = Duration::from_millis(200);
        let accel = LabJackAccelerometer::connect_tcp(daq.address(), accel_config)
            .await
            .unwrap();
        let mut impatient = ManualShaker::new(ChannelOperator(tx), accel, config);
        let e = impatient.set_drive(drive(7.0, 180.0)).await.unwrap_err();
        assert_eq!(e.kind, ErrorKind::Timeout);
        assert!(
            e.message.contains("measured Γ=5.0") || e.message.contains("measured Γ=4.99"),
            "{e}"
        );
        assert!(e.message.contains("wanted Γ=7"), "{e}");
        assert!(!impatient.status().await.unwrap().running);
        shaker.stop().await.unwrap();
        assert!(!shaker.status().await.unwrap().running);
    })
    .await;
}

/// Requests to the run register arrive but their replies are lost: run = 1 takes effect while
/// the driver retries it. Nothing may feed the watchdog meanwhile, so the controller stops on its own within its
/// watchdog time; the stop that follows says plainly that the shaker's state is unknown.
#[tokio::test]
async fn lost_replies_leave_the_shaker_to_the_watchdog_and_say_its_state_is_unknown() {
    bounded(async {
        let (emu, _probe) = emulator().await;
        let c = config();
        let watchdog = c.watchdog_timeout;
        let mut shaker = ModbusShaker::connect_tcp(emu.address(), c).await.unwrap();
        emu.wire()
            .lose_replies_to(RegisterMap::default().run_field().address);
        let watch = async {
            // When the controller started driving, and how long it drove.
            let (mut on, mut off) = (None, None);
            let start = tokio::time::Instant::now();
            while start.elapsed() < Duration::from_secs(2) && off.is_none() {
                let running = emu.snapshot().running;
                match (running, on) {
                    (true, None) => on = Some(tokio::time::Instant::now()),
                    (false, Some(t)) => off = Some(t.elapsed()),
                    _ => {}
                }
                tokio::time::sleep(Duration::from_millis(2)).await;
            }
            off
        };
        let (set, driven_for) = tokio::join!(shaker.set_drive(drive(5.0, 180.0)), watch);
        assert!(set.is_err(), "a drive whose replies were lost succeeded");
        let driven_for = driven_for.expect("the controller never stopped on its own");
        assert!(
            driven_for < watchdog + Duration::from_millis(100),
            "driven for {driven_for:?} with nobody in charge (watchdog {watchdog:?})"
        );
        assert_eq!(emu.snapshot().alarms, vec![Alarm::WatchdogExpired]);
        let asked = tokio::time::Instant::now();
        let e = shaker.stop().await.unwrap_err();
        assert!(
            e.message
                .contains("shaker state unknown: the controller did not confirm stop"),
            "{e}"
        );
        assert!(
            asked.elapsed() <= watchdog + Duration::from_millis(150),
            "the stop was retried for {:?}, past the watchdog's {watchdog:?}",
            asked.elapsed()
        );
    })
    .await;
}

/// No heartbeat goes out for a start the controller has not confirmed: neither while its
/// first writes are retried (their replies lost) nor after it failed.
#[tokio::test]
async fn no_heartbeat_goes_out_for_an_unconfirmed_start() {
    bounded(async {
        let (emu, _probe) = emulator().await;
        let mut shaker = ModbusShaker::connect_tcp(emu.address(), config())
            .await
            .unwrap();
        let map = RegisterMap::default();
        emu.wire()
            .lose_replies_to(map.gamma_setpoint_field().address);
        emu.wire().clear_log();
        assert!(shaker.set_drive(drive(5.0, 180.0)).await.is_err());
        tokio::time::sleep(Duration::from_millis(100)).await;
        let beats: Vec<_> = emu
            .wire()
            .writes()
            .into_iter()
            .filter(|w| matches!(w, Request::WriteSingleRegister(a, _) if *a == map.heartbeat))
            .collect();
        assert!(beats.is_empty(), "{beats:?}");
        assert!(!emu.snapshot().running);
    })
    .await;
}

/// A closed loop that settles in 40 ms with 5 % overshoot.
fn settling_controller() -> ControllerEmulatorConfig {
    ControllerEmulatorConfig {
        settling: Settling {
            time: Duration::from_millis(40),
            overshoot: 0.05,
        },
        tick: Duration::from_millis(1),
        ..ControllerEmulatorConfig::default()
    }
}

#[tokio::test]
async fn a_settling_controller_overshoots_then_settles_and_its_ramp_bit_clears_first() {
    bounded(async {
        let (emu, probe) = emulator_with(ShakerBackend::new, settling_controller()).await;
        let mut c = config();
        c.ramp_rate = 0.0;
        let mut shaker = ModbusShaker::connect_tcp(emu.address(), c).await.unwrap();
        shaker.set_drive(drive(5.0, 180.0)).await.unwrap();
        // A step of the reference: no ramp, so the ramping bit is clear at once while the
        // level still rises from rest.
        let st = shaker.status().await.unwrap();
        assert!(st.running && !st.ramping, "{st:?}");
        assert_eq!(emu.snapshot().reference, 5.0);
        let first = shaker.measured_level().await.unwrap().value();
        assert!(first < 4.9, "the level jumped to {first}");
        // It overshoots by about 5 % (sampled, so a little less than the peak), then settles.
        let mut peak: f64 = 0.0;
        let settled = async {
            loop {
                let m = shaker.measured_level().await.unwrap().value();
                peak = peak.max(m);
                if emu.snapshot().level == 5.0 {
                    break;
                }
            }
        };
        bounded(settled).await;
        assert!(peak > 5.15 && peak <= 5.25 + 1e-6, "peak {peak}");
        assert_eq!(shaker.measured_level().await.unwrap().value(), 5.0);
        assert_eq!(probe.drive(), Some(drive(5.0, 180.0)));
        // The backend heard the settling in steps, at most one per tick, and nothing once
        // settled.
        let calls = probe.calls().len();
        assert!(calls > 5, "{calls} calls to the backend");
        let ticks_to_settle = 1000;
        assert!(calls < ticks_to_settle, "{calls} calls to the backend");
        tokio::time::sleep(Duration::from_millis(30)).await;
        assert_eq!(
            probe.calls().len(),
            calls,
            "a settled loop still calls the backend"
        );
        shaker.stop().await.unwrap();
        assert_eq!(probe.drive(), None);
        assert_eq!(emu.snapshot().level, 0.0);
    })
    .await;
}

#[tokio::test]
async fn with_a_ramp_the_ramp_bit_clears_at_the_ramps_end_while_the_level_settles() {
    bounded(async {
        let config_ = ControllerEmulatorConfig {
            settling: Settling {
                time: Duration::from_millis(300),
                overshoot: 0.05,
            },
            ..settling_controller()
        };
        let (emu, _probe) = emulator_with(ShakerBackend::new, config_).await;
        let mut shaker = ModbusShaker::connect_tcp(emu.address(), config())
            .await
            .unwrap();
        shaker.set_ramp_rate(100.0).await.unwrap();
        shaker.set_drive(drive(5.0, 180.0)).await.unwrap();
        eventually("the ramp's end", Duration::from_secs(2), || {
            emu.snapshot().reference == 5.0
        })
        .await;
        // The ramp took 50 ms; the loop, six times slower, has not caught up.
        let st = shaker.status().await.unwrap();
        assert!(!st.ramping, "{st:?}");
        let m = shaker.measured_level().await.unwrap().value();
        assert!((m - 5.0).abs() > 0.05, "settled already at {m}");
        shaker.stop().await.unwrap();
    })
    .await;
}

#[tokio::test]
async fn out_of_range_emulator_settings_are_refused_naming_the_field() {
    bounded(async {
        let cases: [(&str, ControllerEmulatorConfig); 6] = [
            (
                "settling.overshoot",
                ControllerEmulatorConfig {
                    settling: Settling {
                        time: Duration::from_millis(10),
                        overshoot: 0.9,
                    },
                    ..ControllerEmulatorConfig::default()
                },
            ),
            (
                "settling.time",
                ControllerEmulatorConfig {
                    settling: Settling {
                        time: Duration::from_secs(60),
                        overshoot: 0.0,
                    },
                    ..ControllerEmulatorConfig::default()
                },
            ),
            (
                "reply_latency",
                ControllerEmulatorConfig {
                    reply_latency: Duration::from_secs(5),
                    ..ControllerEmulatorConfig::default()
                },
            ),
            (
                "reply_jitter",
                ControllerEmulatorConfig {
                    reply_jitter: Duration::from_secs(5),
                    ..ControllerEmulatorConfig::default()
                },
            ),
            (
                "tick",
                ControllerEmulatorConfig {
                    tick: Duration::ZERO,
                    ..ControllerEmulatorConfig::default()
                },
            ),
            (
                "watchdog_timeout",
                ControllerEmulatorConfig {
                    watchdog_timeout: Duration::from_millis(5),
                    ..ControllerEmulatorConfig::default()
                },
            ),
        ];
        for (field, config) in cases {
            let (shaker, _) = IdealShaker::new();
            let e = ControllerEmulator::start(ShakerBackend::new(shaker), config)
                .await
                .unwrap_err();
            assert_eq!(e.kind(), std::io::ErrorKind::InvalidInput);
            assert!(e.to_string().contains(field), "{field}: {e}");
        }
        let daq_cases = [
            (
                "noise_rms",
                DaqEmulatorConfig {
                    noise_rms: -1.0,
                    ..DaqEmulatorConfig::default()
                },
            ),
            (
                "resolution",
                DaqEmulatorConfig {
                    resolution: f64::NAN,
                    ..DaqEmulatorConfig::default()
                },
            ),
            (
                "channels",
                DaqEmulatorConfig {
                    channels: 0,
                    ..DaqEmulatorConfig::default()
                },
            ),
            (
                "jitter",
                DaqEmulatorConfig {
                    jitter: Duration::from_secs(2),
                    ..DaqEmulatorConfig::default()
                },
            ),
        ];
        for (field, config) in daq_cases {
            let e = DaqEmulator::start(Arc::new(SineSource::new()), config)
                .await
                .unwrap_err();
            assert!(e.to_string().contains(field), "{field}: {e}");
        }
    })
    .await;
}

#[tokio::test]
async fn replies_wait_for_the_latency_and_faults_still_act_on_top() {
    bounded(async {
        let (emu, probe) = emulator_with(
            ShakerBackend::new,
            ControllerEmulatorConfig {
                reply_latency: Duration::from_millis(40),
                reply_jitter: Duration::from_millis(5),
                ..ControllerEmulatorConfig::default()
            },
        )
        .await;
        let mut c = config();
        c.request_timeout = Duration::from_millis(200);
        let mut shaker = ModbusShaker::connect_tcp(emu.address(), c).await.unwrap();
        let asked = tokio::time::Instant::now();
        shaker.status().await.unwrap();
        // A lower bound only: a sleep never ends early.
        assert!(asked.elapsed() >= Duration::from_millis(40));

        // An injected exception still comes, after the response time.
        emu.wire()
            .set_exception(10, ExceptionCode::IllegalDataAddress);
        let e = shaker.status().await.unwrap_err();
        assert_eq!(e.kind, ErrorKind::Rejected);
        emu.wire().clear_exceptions();
        // A dropped request never gets its reply, however long: the retry absorbs one.
        emu.wire().drop_next(1);
        shaker.status().await.unwrap();
        // Lost replies: the controller took the setpoint, the driver cannot tell and gives up
        // before run = 1, so nothing is driven.
        emu.wire().set_replies_lost(true);
        let e = shaker.set_drive(drive(2.0, 180.0)).await.unwrap_err();
        assert!(e.is_transient(), "{e}");
        emu.wire().set_replies_lost(false);
        assert_eq!(emu.snapshot().setpoint, 2.0);
        assert!(probe.calls().is_empty(), "{:?}", probe.calls());
    })
    .await;
}

/// A constant 1.25 V on AIN0, a sine on AIN1, 12 V (beyond the range) on AIN2.
struct Levels(SineSource);

impl AnalogSource for Levels {
    fn volts(&self, channel: u16) -> f64 {
        match channel {
            0 => 1.25,
            1 => self.0.volts(0),
            2 => 12.0,
            _ => 0.0,
        }
    }
}

#[tokio::test]
async fn the_t7_daq_quantizes_clips_and_adds_reproducible_noise() {
    bounded(async {
        let source = || {
            Arc::new(Levels(SineSource::new().channel(
                0,
                Sine {
                    amplitude: 0.05,
                    frequency: 180.0,
                    phase: 0.0,
                    offset: 0.0,
                },
            )))
        };
        let t7 = DaqEmulatorConfig {
            seed: 11,
            ..DaqEmulatorConfig::t7_ethernet()
        };
        let cal = |ch| AxisCalibration::mv_per_g(ch, 1000.0);
        let mut readings = Vec::new();
        for _ in 0..2 {
            let daq = DaqEmulator::start(source(), t7).await.unwrap();
            let mut accel = LabJackAccelerometer::connect_tcp(
                daq.address(),
                LabJackConfig::new(cal(0), cal(1), cal(2)),
            )
            .await
            .unwrap();
            let mut these = Vec::new();
            for _ in 0..50 {
                these.push(accel.sample().await.unwrap());
            }
            readings.push(these);
        }
        // Same seed, same draws: the constant inputs read the same sequence.
        let constant = |r: &Vec<[f64; 3]>| r.iter().map(|g| (g[0], g[2])).collect::<Vec<_>>();
        assert_eq!(constant(&readings[0]), constant(&readings[1]));
        for g in &readings[0] {
            // 1 V/g: g is volts. Whole counts (to float32 rounding), clipped at 10 V.
            let counts = g[0] / T7_LSB_10V;
            assert!((counts - counts.round()).abs() < 1e-3, "{} V", g[0]);
            assert!((g[0] - 1.25).abs() < 6.0 * 3e-4 + T7_LSB_10V, "{} V", g[0]);
            assert!((g[2] - 10.0).abs() < 1e-6, "{} V", g[2]);
        }
        let spread = readings[0]
            .iter()
            .map(|g| g[0])
            .fold((f64::MAX, f64::MIN), |(lo, hi), v| (lo.min(v), hi.max(v)));
        assert!(spread.1 - spread.0 >= T7_LSB_10V, "no noise: {spread:?}");
    })
    .await;
}

/// The fit through a noisy T7: the amplitude within a few standard errors, and the standard
/// error growing with the noise. At 40 Hz, so that the phase error of the reply jitter (the
/// residual it leaves grows with the frequency) stays below the noise.
#[tokio::test]
async fn the_daq_fit_recovers_a_known_amplitude_under_noise_with_a_growing_uncertainty() {
    bounded(async {
        let mut sigmas = Vec::new();
        for noise in [0.0, 1e-3, 1e-2] {
            let source = Arc::new(SineSource::new().channel(
                0,
                Sine {
                    amplitude: 0.05,
                    frequency: 40.0,
                    phase: 0.3,
                    offset: 0.0,
                },
            ));
            let daq_config = DaqEmulatorConfig {
                noise_rms: noise,
                seed: 5,
                ..DaqEmulatorConfig::t7_ethernet()
            };
            let daq = DaqEmulator::start(source, daq_config).await.unwrap();
            let cal = |ch| AxisCalibration::mv_per_g(ch, 10.0);
            let mut accel = LabJackAccelerometer::connect_tcp(
                daq.address(),
                LabJackConfig::new(cal(0), cal(1), cal(2)),
            )
            .await
            .unwrap();
            let r = accel
                .read_fitted(Hertz::new(40.0).unwrap(), 8)
                .await
                .unwrap();
            let gamma = r.reading.gamma.value();
            // Stated tolerance: 5 standard errors, plus 0.5 % for what is not noise (the
            // quantization's bias, the reply jitter's phase error).
            let tolerance = 5.0 * r.gamma_sigma + 0.005 * 5.0;
            assert!(
                (gamma - 5.0).abs() < tolerance,
                "noise {noise} V: Gamma {gamma} ± {}, {} samples",
                r.gamma_sigma,
                r.samples
            );
            // Where the noise dominates, the standard error is what white noise of that RMS
            // predicts for this many samples, sigma sqrt(2 / n), to within 30 %.
            if noise >= 1e-2 {
                let predicted = noise / 0.01 * (2.0 / r.samples as f64).sqrt();
                let ratio = r.gamma_sigma / predicted;
                assert!(
                    (0.7..1.3).contains(&ratio),
                    "noise {noise}: sigma ratio {ratio}"
                );
            }
            sigmas.push(r.gamma_sigma);
        }
        assert!(sigmas[0] < sigmas[1] && sigmas[1] < sigmas[2], "{sigmas:?}");
        assert!(sigmas[2] > 5.0 * sigmas[1], "{sigmas:?}");
    })
    .await;
}

#[tokio::test]
async fn a_settling_controller_is_confirmed_once_settled_and_refused_if_it_never_settles() {
    bounded(async {
        let (emu, _probe) = emulator_with(ShakerBackend::new, settling_controller()).await;
        let mut c = config();
        c.ramp_rate = 0.0;
        let mut shaker = ModbusShaker::connect_tcp(emu.address(), c).await.unwrap();
        let target = Gamma::new(5.0).unwrap();
        shaker.set_drive(drive(5.0, 180.0)).await.unwrap();
        // Straight after the step the level is far off: a single reading would refuse it.
        let early = shaker.measured_level().await.unwrap().value();
        assert!((early - 5.0).abs() > 0.1, "{early}");
        let got = shaker
            .confirm_level(target, 0.01, Duration::from_secs(2))
            .await
            .unwrap();
        assert!((got.value() - 5.0).abs() <= 0.05, "{got}");
        assert!((emu.snapshot().level - 5.0).abs() <= 0.05);
        shaker.stop().await.unwrap();

        // A loop slower than the wait: refused, saying what was measured.
        let slow = ControllerEmulatorConfig {
            settling: Settling {
                time: Duration::from_secs(5),
                overshoot: 0.05,
            },
            ..settling_controller()
        };
        let (emu, _probe) = emulator_with(ShakerBackend::new, slow).await;
        let mut c = config();
        c.ramp_rate = 0.0;
        let mut shaker = ModbusShaker::connect_tcp(emu.address(), c).await.unwrap();
        shaker.set_drive(drive(5.0, 180.0)).await.unwrap();
        let e = shaker
            .confirm_level(target, 0.01, Duration::from_millis(200))
            .await
            .unwrap_err();
        assert_eq!(e.kind, ErrorKind::Timeout);
        assert!(e.message.contains("has not settled"), "{e}");
        assert!(e.message.contains("not confirmed within 200ms"), "{e}");
        assert_eq!(
            shaker
                .confirm_level(target, 1.5, Duration::ZERO)
                .await
                .unwrap_err()
                .kind,
            ErrorKind::OutOfRange
        );
        // A controller that tripped while being confirmed: its alarm, not a wait.
        emu.raise_alarm(Alarm::AmplifierFault).await;
        let e = shaker
            .confirm_level(target, 0.01, Duration::from_secs(1))
            .await
            .unwrap_err();
        assert_eq!(e.kind, ErrorKind::State);
        assert!(e.message.contains("amplifier fault"), "{e}");
    })
    .await;
}
