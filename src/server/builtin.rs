//! The built-in OpenDoors skill pool: the six colour skills of `skills/`, compiled into the
//! binary (checksums verified on load) and seeded into an empty database.

use crate::policy::SkillPackage;
use crate::service::Library;
use crate::service::error::ServiceResult;
use crate::service::library::NewSkill;

macro_rules! package {
    ($color:literal) => {
        (
            include_bytes!(concat!("../../skills/", $color, "/skill.json")).as_slice(),
            include_bytes!(concat!("../../skills/", $color, "/network.json")).as_slice(),
            include_bytes!(concat!("../../skills/", $color, "/weights.safetensors")).as_slice(),
        )
    };
}

const FILES: [(&[u8], &[u8], &[u8]); 6] = [
    package!("red"),
    package!("green"),
    package!("blue"),
    package!("purple"),
    package!("yellow"),
    package!("grey"),
];

/// The six packages (red, green, blue, purple, yellow, grey), checksums verified.
pub fn packages() -> anyhow::Result<Vec<SkillPackage>> {
    FILES
        .iter()
        .map(|(m, n, w)| SkillPackage::from_files(m, n, w))
        .collect()
}

/// Adds the built-in skills when the database has no skills at all; returns how many.
pub async fn seed(lib: &Library) -> ServiceResult<usize> {
    if lib.store.has_skills() {
        return Ok(0);
    }
    let packages = packages()?;
    for p in &packages {
        lib.put_skill(NewSkill {
            name: p.meta.name.clone(),
            description: p.meta.description.clone(),
            labels: [
                ("world".to_string(), "minigrid-opendoors".to_string()),
                ("source".to_string(), "builtin".to_string()),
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
