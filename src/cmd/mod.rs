//! One module per subcommand.
pub mod battery;
pub mod can;
pub mod ecu;
pub mod export;
pub mod inspect;
pub mod operating_point;
pub mod plant;
pub mod recover;
pub mod replay;
pub mod report;
pub mod resim;
pub mod run;
pub mod test;
pub mod tune;
