mod golden;
mod learning;
