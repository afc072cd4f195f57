//! The skill-library service: domain logic ([`library`]) over the store, and its records.

pub mod error;
pub mod library;
pub mod records;

pub use error::{ServiceError, ServiceResult};
pub use library::{Library, Limits};
