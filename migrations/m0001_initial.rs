//! Schema 1: the initial trees. Skill weights are stored inline in `versions` values.

pub const DESCRIPTION: &str =
    "create trees skills, versions, tasks, demos, controllers, jobs, meta";

pub fn apply(db: &sled::Db) -> sled::Result<()> {
    for tree in [
        "skills",
        "versions",
        "tasks",
        "demos",
        "controllers",
        "jobs",
        "meta",
    ] {
        db.open_tree(tree)?;
    }
    Ok(())
}
