//! Record keys. Names are UTF-8 bytes; numbers are big-endian so key order is number order;
//! a name and a number are joined by a 0 byte (names never hold one: `service::names`).

/// The kinds of stored record, one sled tree each.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Kind {
    SkillHead,
    SkillVersion,
    Task,
    Demo,
    Controller,
    Job,
    Outcome,
}

impl Kind {
    /// How messages and `firl admin verify` name a record of this kind.
    pub fn name(self) -> &'static str {
        match self {
            Kind::SkillHead => "skill",
            Kind::SkillVersion => "skill version",
            Kind::Task => "task",
            Kind::Demo => "demonstration",
            Kind::Controller => "controller",
            Kind::Job => "job",
            Kind::Outcome => "outcome",
        }
    }

    /// The sled tree holding this kind (created by migration 1).
    pub fn tree(self) -> &'static str {
        match self {
            Kind::SkillHead => "skills",
            Kind::SkillVersion => "versions",
            Kind::Task => "tasks",
            Kind::Demo => "demos",
            Kind::Controller => "controllers",
            Kind::Job => "jobs",
            Kind::Outcome => "outcomes",
        }
    }
}

/// `name` (skill heads, tasks).
pub fn name(name: &str) -> Vec<u8> {
    name.as_bytes().to_vec()
}

/// `name 0x00 n:u32` (skill versions, controllers).
pub fn numbered(name: &str, n: u32) -> Vec<u8> {
    [prefix(name).as_slice(), &n.to_be_bytes()].concat()
}

/// `task 0x00 id:u64` (demonstrations).
pub fn demo(task: &str, id: u64) -> Vec<u8> {
    [prefix(task).as_slice(), &id.to_be_bytes()].concat()
}

/// `id:u64` (jobs).
pub fn job(id: u64) -> Vec<u8> {
    id.to_be_bytes().to_vec()
}

/// What every numbered key under `name` starts with.
pub fn prefix(name: &str) -> Vec<u8> {
    let mut k = name.as_bytes().to_vec();
    k.push(0);
    k
}

/// A key of `kind` as people read it: `name` for name keys, `name/N` for `name 0x00 N` keys,
/// the number for job keys.
pub fn label(kind: Kind, key: &[u8]) -> String {
    let show = |b: &[u8]| String::from_utf8_lossy(b).escape_debug().to_string();
    if kind == Kind::Job
        && let Ok(id) = <[u8; 8]>::try_from(key)
    {
        return u64::from_be_bytes(id).to_string();
    }
    match key.iter().position(|&b| b == 0) {
        Some(i) if key.len() - i - 1 <= 8 && key.len() - i > 1 => {
            let n = key[i + 1..]
                .iter()
                .fold(0u64, |n, &b| n << 8 | u64::from(b));
            format!("{}/{n}", show(&key[..i]))
        }
        _ => show(key),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_keep_number_order_and_read_back_as_labels() {
        assert_eq!(numbered("s", 1), b"s\0\0\0\0\x01");
        assert!(numbered("s", 255) < numbered("s", 256));
        assert!(demo("t", 9) < demo("t", 10));
        assert_eq!(
            label(Kind::SkillVersion, &numbered("open-red", 3)),
            "open-red/3"
        );
        assert_eq!(
            label(Kind::Demo, &demo("t", 18_000_000_000)),
            "t/18000000000"
        );
        assert_eq!(label(Kind::Job, &job(42)), "42");
        assert_eq!(label(Kind::Task, &name("task")), "task");
        assert_eq!(label(Kind::Task, b"a\nb"), "a\\nb");
    }
}
