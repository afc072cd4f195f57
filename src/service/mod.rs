//! The skill-library service: domain logic ([`library`] and one module per concept) over
//! the store, and its records.

pub mod act_stream;
pub mod acting;
pub mod controllers;
pub mod corrections;
pub mod demos;
pub mod error;
pub mod jobs;
pub mod library;
pub mod names;
pub mod outcomes;
pub mod paging;
pub mod rollout;
pub mod routing;
pub mod session;
pub mod session_keys;
pub mod skills;
pub mod tasks;
pub mod text;
pub mod unary;
pub mod values;
pub mod verify;

pub use acting::{ActInput, Decision, LiveController};
pub use controllers::FitOutcome;
pub use demos::RawStep;
pub use error::{ServiceError, ServiceResult};
pub use library::{Library, Limits};
pub use skills::NewSkill;
pub use tasks::PoolSpec;
