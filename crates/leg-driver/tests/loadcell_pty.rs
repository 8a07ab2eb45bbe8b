//! The load-cell reader for real: a pseudo-terminal pair stands in for the USB amplifier; the
//! reader opens the slave side through `serialport` at 115200 8N1.

use std::ffi::CStr;
use std::fs::File;
use std::io::Write;
use std::os::fd::FromRawFd;
use std::path::PathBuf;
use std::sync::atomic::Ordering;
use std::sync::mpsc;
use std::time::{Duration, Instant};

use leg_driver::loadcell::{LoadCell, LoadCellConfig, LoadCellError, Nulling};
use leg_driver::rt::now_ns;
use leg_driver::units::Seconds;

/// Open a pty pair; returns the master as a file and the slave's path (the slave fd is kept
/// open by the returned file so the master does not see EIO before the reader opens it).
fn pty() -> (File, File, PathBuf) {
    let mut master: libc::c_int = 0;
    let mut slave: libc::c_int = 0;
    let mut name = [0 as libc::c_char; 128];
    // SAFETY: valid out-pointers; a null termios/winsize is allowed.
    let rc = unsafe {
        libc::openpty(
            &mut master,
            &mut slave,
            name.as_mut_ptr(),
            std::ptr::null(),
            std::ptr::null(),
        )
    };
    assert_eq!(rc, 0, "openpty failed");
    // SAFETY: openpty wrote a NUL-terminated name.
    let path = unsafe { CStr::from_ptr(name.as_ptr()) }
        .to_string_lossy()
        .into_owned();
    // SAFETY: fresh fds owned by us from here on.
    let (m, s) = unsafe { (File::from_raw_fd(master), File::from_raw_fd(slave)) };
    (m, s, PathBuf::from(path))
}

fn cfg(port: PathBuf, nulling: Nulling) -> LoadCellConfig {
    LoadCellConfig {
        port,
        baud: 115_200,
        slope: 0.5,
        bias: 3.0,
        nulling,
        null_samples: 400,
        known_load: 0.0,
        start_timeout: Seconds::si(5.0),
    }
}

/// Wait (deadline 10 s) until the cell reports `want` N; returns its age then, s. A handshake on
/// the published value, so the test does not depend on how fast the reader thread runs.
fn wait_for_force(cell: &LoadCell, want: f64) -> f64 {
    let deadline = Instant::now() + Duration::from_secs(10);
    loop {
        let got = cell.force(now_ns());
        if let Some((f, age)) = got
            && (f - want).abs() < 1e-9
        {
            return age;
        }
        assert!(
            Instant::now() < deadline,
            "load cell never reported {want} N (last {got:?})"
        );
        std::thread::sleep(Duration::from_millis(1));
    }
}

#[test]
fn nulls_on_400_readings_then_reports_calibrated_force_despite_garbage() {
    let (mut master, _slave, path) = pty();
    let (go, wait) = mpsc::channel::<()>();
    let writer = std::thread::spawn(move || {
        // 400 nulling readings around 1000 counts with garbage and an overlong line mixed in.
        let mut text = String::new();
        for i in 0..400 {
            text.push_str(&format!("{}\n", if i % 2 == 0 { 998 } else { 1002 }));
            if i == 100 {
                text.push_str("x#!garbage\n\u{1}\u{2}\n");
                text.push_str(&"7".repeat(500));
                text.push('\n');
            }
        }
        // Then a load: 1200 counts -> 0.5 * (1200 - 1000) = 100 N (start returns once the
        // first reading after nulling is published); later "1100.75" -> 50 N.
        text.push_str("1200\n");
        master.write_all(text.as_bytes()).unwrap();
        wait.recv().unwrap();
        master.write_all(b"garbage\n-\n1100.75\n").unwrap();
        master
    });
    let mut cell = LoadCell::start(&cfg(path, Nulling::Lifted)).unwrap();
    // bias = 0 - 0.5 * 1000
    assert!((cell.bias + 500.0).abs() < 1e-9, "{}", cell.bias);
    let age = wait_for_force(&cell, 100.0);
    assert!(age < 1.0, "{age}");
    go.send(()).unwrap();
    wait_for_force(&cell, 50.0);
    let master = writer.join().unwrap();
    assert!(cell.counters.garbage.load(Ordering::Relaxed) >= 4);
    assert_eq!(cell.counters.overlong.load(Ordering::Relaxed), 1);
    assert_eq!(cell.counters.readings.load(Ordering::Relaxed), 402);
    // The sensor goes silent: the value stays, its age grows (a sleep bounds it from below).
    std::thread::sleep(Duration::from_millis(200));
    let (f, age) = cell.force(now_ns()).unwrap();
    assert!((f - 50.0).abs() < 1e-9 && age >= 0.2, "{f} N, {age} s");
    cell.stop();
    drop(master);
}

#[test]
fn known_load_nulling_sets_the_bias_to_match() {
    let (mut master, _slave, path) = pty();
    let w = std::thread::spawn(move || {
        // Ten nulling readings, then one more: start returns once it is published.
        let text: String = (0..10).map(|_| "200\n").chain(["300\n"]).collect();
        master.write_all(text.as_bytes()).unwrap();
        master
    });
    let mut c = cfg(path, Nulling::Known);
    c.null_samples = 10;
    c.known_load = 36.0;
    let cell = LoadCell::start(&c).unwrap();
    // 36 = 0.5 * 200 + bias -> bias = -64; 300 counts -> 86 N.
    assert!((cell.bias + 64.0).abs() < 1e-9);
    wait_for_force(&cell, 86.0);
    drop(w.join().unwrap());
}

#[test]
fn a_silent_sensor_is_refused_at_start_naming_the_port() {
    let (_master, _slave, path) = pty();
    let mut c = cfg(path.clone(), Nulling::Lifted);
    c.start_timeout = Seconds::si(0.3);
    let e = LoadCell::start(&c).err().unwrap();
    assert!(matches!(e, LoadCellError::Silent { got: 0, .. }), "{e}");
    let msg = e.to_string();
    assert!(
        msg.contains(&path.display().to_string()) && msg.contains("silent"),
        "{msg}"
    );
    let mut c = cfg(PathBuf::from("/dev/does-not-exist-tty"), Nulling::None);
    c.start_timeout = Seconds::si(0.1);
    assert!(matches!(
        LoadCell::start(&c),
        Err(LoadCellError::Open { .. })
    ));
}
