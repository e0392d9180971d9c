//! The serial trigger box driver against its emulator, over pseudo-terminal pairs: the round
//! trips of the protocol table, the fire instant mapped to rig time, and every injected fault
//! ending in the right error kind, in bounded time, with the link working again afterwards.

use kovacs_drivers::retry::Backoff;
use kovacs_drivers::trigger_box::{
    BoxState, Command, Emulator, EmulatorConfig, Fault, InstantBackend, SerialTriggerBox,
    TriggerBackend, TriggerBoxConfig,
};
use kovacs_drivers::{CameraTrigger, ErrorKind, RigTime};
use serialport::SerialPort;
use std::future::Future;
use std::io::{Read, Write};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// Short deadlines, so that each fault costs ~0.25 s, yet long enough for a loaded CI host
/// to schedule the emulator's thread in time.
fn config() -> TriggerBoxConfig {
    TriggerBoxConfig {
        timeout: Duration::from_millis(250),
        fire_timeout: Duration::from_millis(300),
        retry: Backoff {
            attempts: 3,
            initial: Duration::from_millis(5),
            max: Duration::from_millis(20),
        },
        clock_samples: 3,
        ..TriggerBoxConfig::default()
    }
}

/// Every test body runs under this, so that a bug fails the test instead of hanging CI.
async fn bounded<F: Future>(f: F) -> F::Output {
    tokio::time::timeout(Duration::from_secs(5), f)
        .await
        .expect("the test did not finish within 5 s")
}

async fn connect(emu: &Emulator, epoch: Instant) -> SerialTriggerBox {
    SerialTriggerBox::with_connector(emu.connector(), config(), epoch)
        .await
        .expect("the box answers")
}

/// A stand-in for the rig's trigger: fires "now" on the rig clock (`epoch` plus `ahead`
/// seconds, to stand for a simulated clock running ahead of the wall clock), and remembers.
struct RigTrigger {
    epoch: Instant,
    ahead: f64,
    fired: Arc<Mutex<Vec<RigTime>>>,
}

impl CameraTrigger for RigTrigger {
    async fn fire(&mut self) -> kovacs_drivers::error::Result<RigTime> {
        let t = RigTime::from_secs(self.epoch.elapsed().as_secs_f64() + self.ahead);
        self.fired.lock().unwrap().push(t);
        Ok(t)
    }
}

fn rig_backed(
    epoch: Instant,
    ahead: f64,
    looks: EmulatorConfig,
) -> (Emulator, Arc<Mutex<Vec<RigTime>>>) {
    let fired = Arc::new(Mutex::new(Vec::new()));
    let trigger = RigTrigger {
        epoch,
        ahead,
        fired: fired.clone(),
    };
    let backend = TriggerBackend::new(trigger, epoch).unwrap();
    let (emu, _port) = Emulator::spawn_with(backend, looks).unwrap();
    (emu, fired)
}

#[tokio::test]
async fn id_arm_status_fire_time_round_trips() {
    bounded(async {
        let epoch = Instant::now();
        let (emu, port) = Emulator::spawn(InstantBackend).unwrap();
        let mut tbox = SerialTriggerBox::with_port(port, config(), epoch)
            .await
            .unwrap();
        assert_eq!(tbox.identity(), "KOVACS TRIGGER-EMULATOR 1.0");
        assert_eq!(
            tbox.identify().await.unwrap(),
            "KOVACS TRIGGER-EMULATOR 1.0"
        );
        assert_eq!(tbox.status().await.unwrap(), BoxState::Idle);
        tbox.arm().await.unwrap();
        assert!(emu.is_armed());
        assert_eq!(tbox.status().await.unwrap(), BoxState::Armed);

        let before = epoch.elapsed().as_secs_f64();
        let t = tbox.fire().await.unwrap();
        let after = epoch.elapsed().as_secs_f64();
        assert!(t.secs() > before - 0.002 && t.secs() < after + 0.002, "{t}");
        assert_eq!(tbox.status().await.unwrap(), BoxState::Idle, "one-shot");
        assert_eq!(emu.fires(), 1);
        assert_eq!(tbox.last_fire().unwrap().box_us, emu.fire_log()[0]);

        // fire() arms an idle box by itself.
        tbox.fire().await.unwrap();
        assert_eq!(emu.fires(), 2);
        assert_eq!(emu.requests(Command::Fire), 2);

        let map = *tbox.sync_clock().await.unwrap();
        let before = epoch.elapsed().as_secs_f64();
        let now_us = emu.box_time_us();
        let after = epoch.elapsed().as_secs_f64();
        let mapped = map.rig_time(now_us).secs();
        let u = map.uncertainty(now_us);
        assert!(u < 0.05, "uncertainty {u}");
        assert!(
            mapped >= before - u && mapped <= after + u,
            "{mapped} not in [{before}, {after}] +- {u}"
        );
    })
    .await;
}

#[tokio::test]
async fn the_fire_instant_maps_to_the_backends_within_its_uncertainty() {
    bounded(async {
        let epoch = Instant::now();
        // A resonator 0.8 % fast, powered up long ago.
        let looks = EmulatorConfig {
            counter_rate: 1.008,
            counter_offset_us: 7_777_000_000,
            ..EmulatorConfig::default()
        };
        let (emu, fired) = rig_backed(epoch, 0.0, looks);
        // More round trips per refresh than the other tests: the more, the narrower the
        // anchor's interval on a loaded host.
        let cfg = TriggerBoxConfig {
            clock_samples: 8,
            ..config()
        };
        let mut tbox = SerialTriggerBox::with_connector(emu.connector(), cfg, epoch)
            .await
            .unwrap();
        // Not a wait for readiness: it ages the map made at connect time, so that mapping the
        // edge through it (without the refresh after FIRE) would be 2.4 ms off.
        tokio::time::sleep(Duration::from_millis(300)).await;
        // Every edge lies within the bound the driver reports for it (on an idle host a few
        // microseconds; a descheduled thread on a loaded one widens a round trip, and the
        // bound with it), and the typical edge within 2 ms.
        let mut errors = Vec::new();
        for i in 0..5 {
            let t = tbox.fire().await.unwrap();
            let truth = fired.lock().unwrap()[i];
            let error = (t - truth).abs();
            let bound = tbox.last_fire().unwrap().uncertainty;
            assert!(
                error <= bound + 1e-5,
                "fire {i}: {t} vs backend {truth}: error {error} > bound {bound}"
            );
            errors.push(error);
        }
        errors.sort_by(f64::total_cmp);
        assert!(errors[2] < 0.002, "median error {} s", errors[2]);
        assert_eq!(emu.fires(), 5);
    })
    .await;
}

#[tokio::test]
async fn a_rig_clock_far_ahead_of_the_wall_clock_maps_back_too() {
    bounded(async {
        let epoch = Instant::now();
        let (emu, fired) = rig_backed(epoch, 250.0, EmulatorConfig::default());
        let mut tbox = connect(&emu, epoch).await;
        let t = tbox.fire().await.unwrap();
        let truth = fired.lock().unwrap()[0];
        assert!(truth.secs() > 250.0);
        // The emulator's counter rate is exactly nominal, so only the anchor's error counts
        // (the reported bound also allows 1 % drift over the 250 s).
        let anchor = tbox.clock_map().anchor().error;
        assert!(anchor < 0.05, "anchor error {anchor}");
        assert!(
            (t - truth).abs() <= anchor + 1e-5,
            "{t} vs {truth}, anchor +- {anchor}"
        );
    })
    .await;
}

#[tokio::test]
async fn a_query_with_no_reply_times_out_after_its_retries_then_works() {
    bounded(async {
        let (emu, _) = Emulator::spawn(InstantBackend).unwrap();
        let mut tbox = connect(&emu, Instant::now()).await;
        for _ in 0..3 {
            emu.inject(Command::Status, Fault::NoReply);
        }
        let start = Instant::now();
        let e = tbox.status().await.unwrap_err();
        assert_eq!(e.kind, ErrorKind::Timeout, "{e}");
        assert!(
            start.elapsed() < Duration::from_millis(1500),
            "{:?}",
            start.elapsed()
        );
        assert_eq!(emu.requests(Command::Status), 3, "tried `attempts` times");
        assert_eq!(tbox.status().await.unwrap(), BoxState::Idle);
    })
    .await;
}

#[tokio::test]
async fn a_lost_query_reply_is_retried_transparently() {
    bounded(async {
        let (emu, _) = Emulator::spawn(InstantBackend).unwrap();
        let mut tbox = connect(&emu, Instant::now()).await;
        let before = emu.requests(Command::Time);
        emu.inject(Command::Time, Fault::NoReply);
        tbox.sync_clock().await.unwrap();
        assert_eq!(emu.requests(Command::Time) - before, 3 + 1);
        assert_eq!(emu.pending_faults(), 0);
    })
    .await;
}

#[tokio::test]
async fn fire_with_no_reply_is_a_timeout_and_is_never_retried() {
    bounded(async {
        let (emu, _) = Emulator::spawn(InstantBackend).unwrap();
        let mut tbox = connect(&emu, Instant::now()).await;
        emu.inject(Command::Fire, Fault::NoReply);
        let e = tbox.fire().await.unwrap_err();
        assert_eq!(e.kind, ErrorKind::Timeout, "{e}");
        assert!(e.message.contains("may have fired"), "{e}");
        assert_eq!(emu.requests(Command::Fire), 1);
        assert_eq!(emu.fires(), 1, "it did fire, once");
        tbox.fire().await.unwrap();
        assert_eq!(emu.requests(Command::Fire), 2);
        assert_eq!(emu.fires(), 2);
    })
    .await;
}

#[tokio::test]
async fn an_unreadable_fire_reply_is_a_protocol_error_that_may_have_fired() {
    bounded(async {
        let (emu, _) = Emulator::spawn(InstantBackend).unwrap();
        let mut tbox = connect(&emu, Instant::now()).await;
        emu.inject(
            Command::Fire,
            Fault::GarbageInstead(b"OK FIRED soon\n".to_vec()),
        );
        let e = tbox.fire().await.unwrap_err();
        assert_eq!(e.kind, ErrorKind::Protocol, "{e}");
        assert!(e.message.contains("OK FIRED soon"), "{e}");
        assert!(e.message.contains("may have fired"), "{e}");
        assert_eq!((emu.requests(Command::Fire), emu.fires()), (1, 1));
        tbox.fire().await.unwrap();
        assert_eq!((emu.requests(Command::Fire), emu.fires()), (2, 2));
    })
    .await;
}

#[tokio::test]
async fn non_utf8_instead_of_a_reply_is_a_protocol_error_quoting_it_then_resync() {
    bounded(async {
        let (emu, _) = Emulator::spawn(InstantBackend).unwrap();
        let mut tbox = connect(&emu, Instant::now()).await;
        emu.inject(
            Command::Status,
            Fault::GarbageInstead(b"\xff\xfe\x00\n".to_vec()),
        );
        let e = tbox.status().await.unwrap_err();
        assert_eq!(e.kind, ErrorKind::Protocol, "{e}");
        assert!(e.message.contains(r"\xff\xfe\x00"), "{e}");
        assert_eq!(
            emu.requests(Command::Status),
            1,
            "a Protocol error is not retried"
        );
        assert_eq!(tbox.status().await.unwrap(), BoxState::Idle);
    })
    .await;
}

#[tokio::test]
async fn an_unexpected_line_before_the_reply_is_reported_and_the_reply_discarded() {
    bounded(async {
        let (emu, _) = Emulator::spawn(InstantBackend).unwrap();
        let mut tbox = connect(&emu, Instant::now()).await;
        emu.inject(
            Command::Id,
            Fault::GarbageBefore(b"#BOOT v0.9\r\n".to_vec()),
        );
        let e = tbox.identify().await.unwrap_err();
        assert_eq!(e.kind, ErrorKind::Protocol, "{e}");
        assert!(e.message.contains("#BOOT v0.9"), "{e}");
        // The "OK ID" that followed must not be taken for the reply to STATUS?.
        assert_eq!(tbox.status().await.unwrap(), BoxState::Idle);
        tbox.fire().await.unwrap();
    })
    .await;
}

#[tokio::test]
async fn garbage_glued_to_a_reply_is_quoted_escaped() {
    bounded(async {
        let (emu, _) = Emulator::spawn(InstantBackend).unwrap();
        let mut tbox = connect(&emu, Instant::now()).await;
        emu.inject(Command::Status, Fault::GarbageBefore(b"\x1b[2J".to_vec()));
        let e = tbox.status().await.unwrap_err();
        assert_eq!(e.kind, ErrorKind::Protocol, "{e}");
        assert!(e.message.contains(r"\x1b[2JOK STATUS IDLE"), "{e}");
        assert_eq!(tbox.status().await.unwrap(), BoxState::Idle);
    })
    .await;
}

#[tokio::test]
async fn a_partial_reply_is_a_protocol_error_then_the_clock_syncs() {
    bounded(async {
        let (emu, _) = Emulator::spawn(InstantBackend).unwrap();
        let mut tbox = connect(&emu, Instant::now()).await;
        emu.inject(Command::Time, Fault::GarbageInstead(b"OK TI".to_vec()));
        let start = Instant::now();
        let e = tbox.sync_clock().await.unwrap_err();
        assert_eq!(e.kind, ErrorKind::Protocol, "{e}");
        assert!(
            e.message.contains("partial") && e.message.contains("OK TI"),
            "{e}"
        );
        assert!(start.elapsed() < Duration::from_secs(1));
        tbox.sync_clock().await.unwrap();
    })
    .await;
}

#[tokio::test]
async fn an_err_reply_is_rejected_with_code_and_text_and_not_retried() {
    bounded(async {
        let (emu, _) = Emulator::spawn(InstantBackend).unwrap();
        let mut tbox = connect(&emu, Instant::now()).await;
        let fault = Fault::Error {
            code: 9,
            text: "SUPPLY LOW".into(),
        };
        emu.inject(Command::Arm, fault.clone());
        let e = tbox.arm().await.unwrap_err();
        assert_eq!(e.kind, ErrorKind::Rejected, "{e}");
        assert!(e.message.contains("ERR 9 SUPPLY LOW"), "{e}");
        assert_eq!(emu.requests(Command::Arm), 1);
        assert!(!emu.is_armed());

        emu.inject(Command::Fire, fault);
        let e = tbox.fire().await.unwrap_err();
        assert_eq!(e.kind, ErrorKind::Rejected, "{e}");
        assert_eq!((emu.requests(Command::Fire), emu.fires()), (1, 0));
        tbox.fire().await.unwrap();
        assert_eq!(emu.fires(), 1);
    })
    .await;
}

#[tokio::test]
async fn a_port_closed_at_fire_is_disconnected_not_retried_and_the_next_fire_reconnects() {
    bounded(async {
        let (emu, _) = Emulator::spawn(InstantBackend).unwrap();
        let mut tbox = connect(&emu, Instant::now()).await;
        emu.inject(Command::Fire, Fault::ClosePort);
        let e = tbox.fire().await.unwrap_err();
        assert_eq!(e.kind, ErrorKind::Disconnected, "{e}");
        assert_eq!((emu.requests(Command::Fire), emu.fires()), (1, 0));
        tbox.fire().await.unwrap();
        assert_eq!((emu.requests(Command::Fire), emu.fires()), (2, 1));
    })
    .await;
}

#[tokio::test]
async fn a_port_closed_at_a_query_reconnects_within_the_retries() {
    bounded(async {
        let (emu, _) = Emulator::spawn(InstantBackend).unwrap();
        let mut tbox = connect(&emu, Instant::now()).await;
        tbox.arm().await.unwrap();
        emu.inject(Command::Status, Fault::ClosePort);
        assert_eq!(
            tbox.status().await.unwrap(),
            BoxState::Armed,
            "same box after replug"
        );
        assert_eq!(emu.requests(Command::Status), 2);
    })
    .await;
}

#[tokio::test]
async fn a_closed_port_that_cannot_be_reopened_stays_disconnected() {
    bounded(async {
        let (emu, port) = Emulator::spawn(InstantBackend).unwrap();
        let mut tbox = SerialTriggerBox::with_port(port, config(), Instant::now())
            .await
            .unwrap();
        emu.inject(Command::Status, Fault::ClosePort);
        let start = Instant::now();
        let e = tbox.status().await.unwrap_err();
        assert_eq!(e.kind, ErrorKind::Disconnected, "{e}");
        assert!(start.elapsed() < Duration::from_secs(1));
        let e = tbox.fire().await.unwrap_err();
        assert_eq!(e.kind, ErrorKind::Disconnected, "{e}");
        assert!(e.message.starts_with("not fired"), "{e}");
        assert_eq!(emu.requests(Command::Fire), 0);
    })
    .await;
}

#[tokio::test]
async fn open_by_path_talks_to_the_box_and_a_missing_port_is_disconnected() {
    bounded(async {
        let (emu, port) = Emulator::spawn(InstantBackend).unwrap();
        // The driver opens the pty by its name, as it opens /dev/ttyACM0; `port` stays open so
        // that the pty does not hang up.
        let path = port.name().expect("a pty slave has a path");
        let cfg = TriggerBoxConfig {
            port: path,
            ..config()
        };
        let mut tbox = SerialTriggerBox::open(cfg, Instant::now()).await.unwrap();
        tbox.fire().await.unwrap();
        assert_eq!(emu.fires(), 1);

        let missing = TriggerBoxConfig {
            port: "/dev/kovacs-no-such-trigger-box".into(),
            ..config()
        };
        let e = SerialTriggerBox::open(missing, Instant::now())
            .await
            .unwrap_err();
        assert_eq!(e.kind, ErrorKind::Disconnected, "{e}");
        assert!(e.message.contains("kovacs-no-such-trigger-box"), "{e}");
    })
    .await;
}

#[tokio::test]
async fn an_invalid_config_is_refused_naming_the_field() {
    bounded(async {
        let (_emu, port) = Emulator::spawn(InstantBackend).unwrap();
        let cfg = TriggerBoxConfig {
            clock_samples: 0,
            ..config()
        };
        let e = SerialTriggerBox::with_port(port, cfg, Instant::now())
            .await
            .unwrap_err();
        assert_eq!(e.kind, ErrorKind::OutOfRange);
        assert!(e.message.contains("clock_samples"), "{e}");
    })
    .await;
}

/// The emulator's side of the table, line by line, without the driver.
#[test]
fn the_emulator_speaks_the_table() {
    let (emu, mut port) = Emulator::spawn(InstantBackend).unwrap();
    let mut ask = |line: &[u8]| -> String {
        port.write_all(line).unwrap();
        let start = Instant::now();
        let mut got = Vec::new();
        let mut b = [0u8; 128];
        while !got.ends_with(b"\n") {
            assert!(
                start.elapsed() < Duration::from_secs(2),
                "no reply to {line:?}"
            );
            if let Ok(n) = port.read(&mut b) {
                got.extend_from_slice(&b[..n]);
            }
        }
        String::from_utf8(got).unwrap()
    };
    assert_eq!(ask(b"ID?\n"), "OK ID KOVACS TRIGGER-EMULATOR 1.0\n");
    assert_eq!(ask(b"STATUS?\r\n"), "OK STATUS IDLE\n");
    assert_eq!(ask(b"FIRE\n"), "ERR 2 NOT ARMED\n");
    assert_eq!(ask(b"ARM\n"), "OK ARMED\n");
    assert_eq!(ask(b"ARM\n"), "OK ARMED\n");
    assert_eq!(ask(b"STATUS?\n"), "OK STATUS ARMED\n");
    let fired = ask(b"FIRE\n");
    let t_us: u64 = fired
        .trim()
        .strip_prefix("OK FIRED ")
        .unwrap()
        .parse()
        .unwrap();
    assert_eq!(emu.fire_log(), vec![t_us]);
    let time = ask(b"TIME?\n");
    let now_us: u64 = time
        .trim()
        .strip_prefix("OK TIME ")
        .unwrap()
        .parse()
        .unwrap();
    assert!(now_us >= t_us);
    assert_eq!(ask(b"FIRE\n"), "ERR 2 NOT ARMED\n");
    assert_eq!(
        ask(b"SELF-DESTRUCT\n"),
        "ERR 1 UNKNOWN COMMAND SELF-DESTRUCT\n"
    );
    let mut long = vec![b'X'; 100];
    long.push(b'\n');
    assert_eq!(ask(&long), "ERR 4 LINE TOO LONG\n");
    assert_eq!(ask(b"ID?\n"), "OK ID KOVACS TRIGGER-EMULATOR 1.0\n");
    assert_eq!(emu.fires(), 1);
}
