//! FIRL (Fast Imitation and policy Reuse Learning): a controller over a pool of frozen skills,
//! fitted from a few demonstrations with the (reward-augmented) imitation loss.
//!
//! The pieces, in the order a fit uses them:
//! - [`evidence`]: what each skill says about each demonstration step (its action, the
//!   likelihood of the demonstrated one) and the automatic match rule for continuous actions;
//! - [`matching`]: the indicator `I(a_{t,i}, a^d_t)`, computed once per demonstration;
//! - [`select`]: automatic observation minimization (which named features the controller reads);
//! - [`loss`]: `L`, the paper's reward-augmented `L'`, and documented variants;
//! - [`controller`]: the controller network `π_φ(w | s^m)` and skill selection;
//! - [`fit`]: the training loop with early stopping;
//! - [`quality`]: the fit report and the quality gate;
//! - [`agent`]: a fitted controller plus its pool, acting in the world;
//! - [`play`]: a fitted controller playing a world of float-vector skills.

pub mod agent;
pub mod controller;
pub mod evidence;
pub mod fit;
pub mod loss;
pub mod matching;
pub mod play;
pub mod quality;
pub mod select;

pub use agent::{
    ControllerInput, FirlAgent, FirlModel, FirlOptions, InputChoice, fit_model, match_table,
};
pub use controller::{Controller, ControllerConfig, Selection};
pub use fit::{FitConfig, FitData, FitError, FitReport, fit_controller};
pub use loss::StepWeighting;
pub use matching::{ActionMatch, MatchKernel, MatchTable, SkillAction};
pub use quality::{FitQuality, GateThresholds};
pub use select::{FeatureSelection, select_features};
