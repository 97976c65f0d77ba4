//! hrl-orchestrator: the gRPC control plane (JobService), the SQLite job store, the local and
//! Kubernetes launchers, and the `hrl` command-line client.
//!
//! Not implemented yet: this crate is the room for the control-plane issue (issue 6).
