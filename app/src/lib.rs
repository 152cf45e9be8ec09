//! The `fvv` application: the command line and the studio editor.
//!
//! Rule: this crate may depend on every other crate of the workspace; no
//! crate depends on it. Algorithms live in `fvv-core`; this crate parses
//! arguments, shows progress and formats reports. Inside it, modules point
//! one way: [`cli`] → [`report`] and [`studio`] → [`console`]; the studio
//! and the reports never import from the command line.

pub mod cli;
pub mod console;
pub mod report;
pub mod studio;
