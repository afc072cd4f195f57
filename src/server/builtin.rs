//! Seeding: one of the built-in grid-world pools (`policy::builtin`) goes into an empty
//! database, the unseen-cell pool unless the config names another.

pub use crate::policy::builtin::{BuiltinPool, packages};
use crate::service::Library;
use crate::service::NewSkill;
use crate::service::error::ServiceResult;

/// Adds the built-in pool `pool` when the database has no skills at all; returns how many.
pub async fn seed(lib: &Library, pool: BuiltinPool) -> ServiceResult<usize> {
    if lib.store.has_skills()? {
        return Ok(0);
    }
    let packages = pool.packages()?;
    for p in &packages {
        lib.put_skill(NewSkill {
            name: p.meta.name.clone(),
            description: p.meta.description.clone(),
            labels: [
                ("world".to_string(), "minigrid-opendoors".to_string()),
                ("source".to_string(), "builtin".to_string()),
                ("pool".to_string(), pool.name().to_string()),
            ]
            .into(),
            observation: p.meta.observation.clone(),
            action: p.meta.action.clone(),
            network: p.network.clone(),
            weights: p.weights.clone(),
            // Only into an empty database: there is no earlier version to differ from.
            breaking_change: false,
        })
        .await?;
    }
    Ok(packages.len())
}
