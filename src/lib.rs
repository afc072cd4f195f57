//! firl: Fast Imitation and policy Reuse Learning.
//!
//! A pool of frozen skills (small policy nets trained with PPO) is steered by a controller fitted
//! from one human demonstration; see docs/firl.md for the method and docs/service.md for the service.

pub mod admin;
pub mod api;
pub mod bench;
pub mod cli;
pub mod client;
pub mod demo;
pub mod env;
pub mod learn;
pub mod policy;
pub mod records;
pub mod render;
pub mod reproduce;
pub mod robot;
pub mod server;
pub mod service;
pub mod store;
pub mod teach;
pub mod telemetry;
pub mod valves;
pub mod world;
