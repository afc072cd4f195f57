mod cli;
mod golden;
mod learning;
mod library;
