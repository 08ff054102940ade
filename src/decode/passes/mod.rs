//! The CPU-only passes of the decode stage, run on the host after the kernel (or its twin)
//! on either device: the Gray edge level measured from the line shifts ([`edge`]), settling
//! the stripe of inconsistent pixels from their neighbours ([`settle`]) and the jump test for
//! flying pixels ([`flying`]).

pub mod edge;
pub mod flying;
pub mod settle;
