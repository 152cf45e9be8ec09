//! The `fvv` application: the command line and the studio editor.
//!
//! Rule: this crate may depend on every other crate of the workspace; no
//! crate depends on it. Algorithms live in `fvv-core`; this crate parses
//! arguments, shows progress and formats reports.

pub mod bench;
pub mod cli;
pub mod flowbench;
pub mod propagate;
pub mod studio;
