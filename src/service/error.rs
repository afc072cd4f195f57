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

pub fn invalid(msg: impl Into<String>) -> ServiceError {
    ServiceError::InvalidArgument(msg.into())
}

pub fn not_found(msg: impl Into<String>) -> ServiceError {
    ServiceError::NotFound(msg.into())
}

pub fn precondition(msg: impl Into<String>) -> ServiceError {
    ServiceError::FailedPrecondition(msg.into())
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
            ServiceError::Internal(err) => {
                tracing::error!(error = %format!("{err:#}"), "internal error");
                Code::Internal
            }
        };
        tonic::Status::new(code, e.to_string())
    }
}

impl From<sled::Error> for ServiceError {
    fn from(e: sled::Error) -> Self {
        ServiceError::Internal(e.into())
    }
}
