//! One module per subcommand: its arguments and its `run`.

pub mod bench;
pub mod collect;
pub mod dataset;
pub mod eval;
pub mod open_loop;
pub mod quickstart;
pub mod reproduce;
pub mod sim;
pub mod tob;
pub mod train;
