mod cli;
mod golden;
mod learning;
