//! hitchbench-plant: the tractor-plough-soil model of Langer (2017), in six blocks.
//!
//! Pure, synchronous and deterministic: no I/O beyond parsing text handed in, no clocks, no
//! async. Every quantity is SI inside (N, m, s, rad, Pa); names carry the unit.
//!
//! Blocks (one module each): [`multibody`] (1), [`plough`] (2), [`equilibrium`] (3),
//! [`tire`] (4), [`slip`] (5), [`field`] (6); plus the lift ([`hydraulics`], the default, and the
//! first-order [`hitch_actuator`]) and the integrating [`plant::Plant`].

pub mod config;
pub mod driveline;
pub mod dynamics;
pub mod equilibrium;
pub mod field;
pub mod hitch_actuator;
pub mod hydraulics;
pub mod multibody;
pub mod plant;
pub mod plough;
pub mod slip;
pub mod soil;
pub mod tire;
pub mod vehicle;

/// Standard gravity [m/s^2].
pub const G_MPS2: f64 = 9.806_65;
