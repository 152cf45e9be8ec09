//! The fvv command line.
