//! The client side, for actors and learners: a [`sink::ChunkSink`] buffers chunks until
//! replay acknowledges them and re-sends after reconnecting; a [`source::BatchSource`] yields
//! batches. [`grpc_client`] implements both over gRPC (the shm ones are in `crate::shm`).

pub mod grpc_client;
pub mod sink;
pub mod source;
