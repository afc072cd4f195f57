//! Domain errors of the service, each mapping to one gRPC status code.

use thiserror::Error;

#[derive(Debug, Error)]
pub enum ServiceError {
    #[error("{0}")]
    InvalidArgument(String),
    #[error("{0}")]
    NotFound(String),
    #[error("{0}")]
    AlreadyExists(String),
    #[error("{0}")]
    FailedPrecondition(String),
    #[error("{0}")]
    ResourceExhausted(String),
    /// Work stopped because its caller asked (a cancelled fit).
    #[error("cancelled")]
    Cancelled,
    #[error("internal error: {0:#}")]
    Internal(#[from] anyhow::Error),
}

pub type ServiceResult<T> = Result<T, ServiceError>;

impl ServiceError {
    /// The same error with its field path placed under `parent` (a check written for
    /// `pool` answering for `spec.pool`); internal errors name no field and stay as they are.
    pub fn under(self, parent: &str) -> ServiceError {
        use ServiceError::*;
        let at = |m: String| format!("{parent}.{m}");
        match self {
            InvalidArgument(m) => InvalidArgument(at(m)),
            NotFound(m) => NotFound(at(m)),
            AlreadyExists(m) => AlreadyExists(at(m)),
            FailedPrecondition(m) => FailedPrecondition(at(m)),
            ResourceExhausted(m) => ResourceExhausted(at(m)),
            other => other,
        }
    }
}

/// Echoed client values are cut to this many characters (messages travel in trailers).
pub const SHOWN_CHARS: usize = 64;

/// How an error message echoes a value a client sent (a name, a kind, a digest, a list):
/// its `Debug` form, cut to [`SHOWN_CHARS`] characters with an ellipsis. Every echoed client
/// string goes through here, so a 20 KB name never lands in a trailer or a log line.
pub fn shown(value: &(impl std::fmt::Debug + ?Sized)) -> String {
    let full = format!("{value:?}");
    match full.char_indices().nth(SHOWN_CHARS) {
        Some((cut, _)) => format!("{}…", &full[..cut]),
        None => full,
    }
}

/// A backstop for messages that quote client data from deeper layers (a tensor name in a
/// safetensors error): no status message exceeds this many bytes.
pub const MAX_STATUS_MESSAGE: usize = 1024;

fn bounded(mut message: String) -> String {
    if message.len() > MAX_STATUS_MESSAGE {
        let mut cut = MAX_STATUS_MESSAGE;
        while !message.is_char_boundary(cut) {
            cut -= 1;
        }
        message.truncate(cut);
        message.push('…');
    }
    message
}

pub fn invalid(msg: impl Into<String>) -> ServiceError {
    ServiceError::InvalidArgument(msg.into())
}

pub fn not_found(msg: impl Into<String>) -> ServiceError {
    ServiceError::NotFound(msg.into())
}

pub fn precondition(msg: impl Into<String>) -> ServiceError {
    ServiceError::FailedPrecondition(msg.into())
}

/// firl's own fault, as a client sees it: logged in full with an id, answered with the id and
/// no detail (details name server paths). A full volume is the operator's to fix and the
/// client's to retry, so it is RESOURCE_EXHAUSTED, still without the path; so is a store
/// backend that is full or refused a request as too large, and one that cannot be reached
/// is UNAVAILABLE (retry later). Their messages name no paths, so they are passed on.
fn internal_status(err: &anyhow::Error) -> tonic::Status {
    static NEXT_ID: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(1);
    let id = NEXT_ID.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    if let Some(store) = err
        .chain()
        .find_map(|c| c.downcast_ref::<crate::store::StoreError>())
    {
        tracing::warn!(error = %format!("{err:#}"), error_id = id, "the store refused");
        return match store {
            crate::store::StoreError::Exhausted(m) => {
                tonic::Status::resource_exhausted(bounded(format!("{m} (error {id})")))
            }
            crate::store::StoreError::Unavailable(m) => tonic::Status::unavailable(bounded(
                format!("{m} (error {id}); retry once the store is back"),
            )),
        };
    }
    let full = err.chain().any(|cause| {
        cause
            .downcast_ref::<std::io::Error>()
            .is_some_and(|io| io.kind() == std::io::ErrorKind::StorageFull)
            || cause.to_string().contains("No space left on device")
    });
    tracing::error!(error = %format!("{err:#}"), error_id = id, "internal error");
    if full {
        return tonic::Status::resource_exhausted(format!(
            "the server's data volume is full; nothing was stored (error {id} in the server log); retry once the operator has made room"
        ));
    }
    tonic::Status::internal(format!(
        "internal error {id}: the server log has the details"
    ))
}

impl From<ServiceError> for tonic::Status {
    fn from(e: ServiceError) -> tonic::Status {
        use tonic::Code;
        let code = match &e {
            ServiceError::InvalidArgument(_) => Code::InvalidArgument,
            ServiceError::NotFound(_) => Code::NotFound,
            ServiceError::AlreadyExists(_) => Code::AlreadyExists,
            ServiceError::FailedPrecondition(_) => Code::FailedPrecondition,
            ServiceError::ResourceExhausted(_) => Code::ResourceExhausted,
            ServiceError::Cancelled => Code::Cancelled,
            ServiceError::Internal(err) => return internal_status(err),
        };
        tonic::Status::new(code, bounded(e.to_string()))
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn shown_cuts_long_values() {
        assert_eq!(super::shown("red"), "\"red\"");
        let long = super::shown(&"é".repeat(20_000));
        assert_eq!(long.chars().count(), super::SHOWN_CHARS + 1);
        assert!(long.ends_with('…'));
        let status = tonic::Status::from(super::invalid(format!(
            "weights_chunk: {}",
            "x".repeat(20_000)
        )));
        assert!(status.message().starts_with("weights_chunk: xx"));
        assert!(status.message().len() <= super::MAX_STATUS_MESSAGE + '…'.len_utf8());
    }
}
