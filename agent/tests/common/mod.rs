//! Code shared by the integration tests of this crate (each test binary uses a part).

#[allow(dead_code)]
pub mod api;
#[allow(dead_code)]
pub mod point_reach;
