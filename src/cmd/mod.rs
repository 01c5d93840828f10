//! One module per subcommand.
pub mod can;
pub mod ecu;
pub mod operating_point;
pub mod plant;
pub mod recover;
pub mod run;
