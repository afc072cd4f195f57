//! Schema 3: episode outcomes. `outcomes` holds each controller version's counts;
//! `episode_ids` (task 0x00 episode id → version:u32 BE, seq:u64 BE) and `episode_log`
//! (task 0x00 version:u32 BE seq:u64 BE → episode id) remember each version's latest
//! reported episode ids, so a retried report is not counted twice.

pub const DESCRIPTION: &str = "create trees outcomes, episode_ids, episode_log";

pub fn apply(db: &sled::Db) -> sled::Result<()> {
    for tree in ["outcomes", "episode_ids", "episode_log"] {
        db.open_tree(tree)?;
    }
    Ok(())
}
