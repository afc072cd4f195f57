mod cli;
mod golden;
mod learning;
mod library;
mod reproduce;
mod service;
