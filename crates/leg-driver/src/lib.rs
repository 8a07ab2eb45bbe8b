//! # leg-driver
//!
//! The robot-side program of the 2-DoF leg: MIT-protocol or MyActuator RMD-X (V3) motors on SocketCAN, a 1 kHz PD loop
//! with the GRF estimators inside, the load cell on a serial port, lossless MCAP logging, and
//! safety (limits, watchdogs, fault handling). `leg-driver run --sim` runs the same loop
//! against the rapier simulator behind an in-process mock CAN bus speaking the same bytes.
//!
//! Modules: [`can`] (bus trait, SocketCAN, mock with fault injection), [`protocol`] (motor
//! protocols), [`transmission`], [`loadcell`], [`config`], [`control`] (PD and limits),
//! [`driver`] (the loop), [`safety`] (the output guard), [`sim`] (simulated motors),
//! [`mcaplog`] (logging and reading), [`export`] (measured-log CSV), [`emulate`] (simulated
//! motors on a real CAN interface), [`estimators`], [`rt`] (timing, real-time setup).

#![warn(missing_docs)]

pub mod app;
pub mod can;
pub mod config;
pub mod control;
pub mod driver;
pub mod emulate;
pub mod estimators;
pub mod export;
pub mod latency;
pub mod latest;
pub mod loadcell;
pub mod mcaplog;
pub mod protocol;
pub mod record;
pub mod reference;
pub mod rt;
pub mod safety;
pub mod signals;
pub mod sim;
pub mod stats;
pub mod stopinput;
pub mod transmission;
pub mod units;
