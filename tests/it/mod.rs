mod cli;
mod golden;
mod learning;
mod library;
mod pool_check;
mod reproduce;
mod sb3;
mod service;
