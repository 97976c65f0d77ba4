//! The bearer token every JobService call must carry (`authorization: Bearer <token>`).
//! Health needs none. A refused call never reaches a handler, so it changes nothing.

use std::sync::Arc;

use tonic::{Request, Status};

#[derive(Clone)]
pub struct BearerAuth {
    token: Arc<str>,
}

impl BearerAuth {
    pub fn new(token: &str) -> BearerAuth {
        assert!(
            !token.is_empty(),
            "an empty token would let every caller in"
        );
        BearerAuth {
            token: token.into(),
        }
    }

    /// Ok if `request` carries the token.
    pub fn check<T>(&self, request: &Request<T>) -> Result<(), Status> {
        let Some(value) = request.metadata().get("authorization") else {
            return Err(Status::unauthenticated(
                "missing 'authorization: Bearer <token>' metadata (the token is in the \
                 orchestrator's config or its HRL_TOKEN environment variable)",
            ));
        };
        let presented = value
            .to_str()
            .ok()
            .and_then(|v| v.strip_prefix("Bearer "))
            .unwrap_or_default();
        if !constant_time_eq(presented.as_bytes(), self.token.as_bytes()) {
            return Err(Status::unauthenticated("wrong bearer token"));
        }
        Ok(())
    }
}

/// Compares without returning early at the first differing byte.
fn constant_time_eq(a: &[u8], b: &[u8]) -> bool {
    a.len() == b.len() && a.iter().zip(b).fold(0u8, |acc, (x, y)| acc | (x ^ y)) == 0
}

impl tonic::service::Interceptor for BearerAuth {
    fn call(&mut self, request: Request<()>) -> Result<Request<()>, Status> {
        self.check(&request)?;
        Ok(request)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn with(value: Option<&str>) -> Request<()> {
        let mut request = Request::new(());
        if let Some(value) = value {
            request
                .metadata_mut()
                .insert("authorization", value.parse().unwrap());
        }
        request
    }

    #[test]
    fn only_the_exact_bearer_token_passes() {
        let auth = BearerAuth::new("s3cret");
        assert!(auth.check(&with(Some("Bearer s3cret"))).is_ok());
        for refused in [
            None,
            Some("Bearer s3cre"),
            Some("Bearer s3cret2"),
            Some("s3cret"),
            Some("Basic s3cret"),
        ] {
            let status = auth.check(&with(refused)).unwrap_err();
            assert_eq!(status.code(), tonic::Code::Unauthenticated, "{refused:?}");
        }
    }
}
