//! # leg-driver
//!
//! The robot-side program of the 2-DoF leg: MIT-protocol or MyActuator RMD-X (V3) motors on SocketCAN, a 1 kHz PD loop
//! with the GRF estimators inside, the load cell on a serial port, lossless MCAP logging, and
//! safety (limits, watchdogs, fault handling). `leg-driver run --sim` runs the same loop
//! against the rapier simulator behind an in-process mock CAN bus speaking the same bytes.
//!
//! Modules: [`can`] (bus trait, SocketCAN, mock with fault injection), [`protocol`] (motor
//! protocols), [`transmission`], [`loadcell`], [`config`], [`control`] (PD and limits),
//! [`driver`] (the loop, one line per stage), [`hardware`] (the hardware interface: lifecycle,
//! read, write; the CAN backend), [`supervisor`] (watchdogs, limits and the mode machine as a
//! pure step), [`reference`] (what the loop follows), [`setpoints`] (soft start, homing, then the reference), [`controller`] (the command of
//! each mode), [`sensors`] (load cell, simulator truth), [`clock`] (real or logical time),
//! [`safety`] (the output guard), [`sim`] (simulated motors),
//! [`mcaplog`] (logging and reading), [`export`] (measured-log CSV), [`emulate`] (simulated
//! motors on a real CAN interface), [`estimators`], [`rt`] (timing, real-time setup).

#![warn(missing_docs)]

pub mod app;
pub mod can;
pub mod clock;
pub mod config;
pub mod control;
pub mod controller;
pub mod driver;
pub mod emulate;
pub mod estimators;
pub mod export;
pub mod hardware;
pub mod latency;
pub mod latest;
pub mod loadcell;
pub mod mcaplog;
pub mod protocol;
pub mod record;
pub mod reference;
pub mod rt;
pub mod safety;
pub mod sensors;
pub mod setpoints;
pub mod signals;
pub mod sim;
pub mod stats;
pub mod stopinput;
pub mod supervisor;
pub mod transmission;
pub mod units;
