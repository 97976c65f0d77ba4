//! The service around the core: [`server::ReplayServer`] starts the [`grpc_server`] front end
//! and the shm front end (`crate::shm::server`) over one `Replay`, configured by
//! [`service_config`], stopped by [`shutdown`]; both front ends wait on the rate limiter
//! through [`admission`].

pub mod admission;
pub mod grpc_server;
pub mod server;
pub mod service_config;
pub mod shutdown;
