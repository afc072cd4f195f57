//! The stored records: one JSON value per key, each with a `v` format marker, decoded through
//! frozen types owned by the store ([`v1`]) and converted to and from the service's records
//! (`crate::records`) with exhaustive `From`/`TryFrom`. A field renamed or added in
//! `learn/`, `policy/` or the service changes nothing stored: the conversion stops compiling
//! until the stored form decides what to do with it (a new `v2` next to `v1`, decoded by `v`).
//!
//! Decoding reads `v` first and dispatches on it; a `v` this binary does not know is an error
//! naming the record kind, its key and the version.

pub mod v1;

use super::keys;
pub use super::keys::Kind;
use crate::demo::DemoStep;
use crate::records::{
    ControllerRecord, DemoRecord, JobRecord, OutcomeRecord, SkillHead, SkillVersionRecord,
    TaskRecord,
};
use serde::Serialize;
use serde::de::DeserializeOwned;
use std::fmt;

impl fmt::Display for Kind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// A stored value that does not decode.
#[derive(Debug, thiserror::Error)]
#[error("{kind} {key}: {problem}")]
pub struct DecodeError {
    pub kind: Kind,
    /// The record's key as people read it (`keys::label`).
    pub key: String,
    pub problem: Problem,
}

#[derive(Debug, thiserror::Error)]
pub enum Problem {
    #[error("does not decode: {0}")]
    Json(#[from] serde_json::Error),
    #[error("format v{found} is unknown to this firl binary, which reads {reads}")]
    UnknownVersion { found: u32, reads: &'static str },
    #[error("does not decode: {0}")]
    Invalid(String),
}

/// A record kind the store keeps: its key, and its stored form in every format version.
pub trait Record: Sized {
    const KIND: Kind;
    /// This record's key in its tree.
    fn key(&self) -> Vec<u8>;
    /// Decodes a stored value by its `v` marker (`key` names it in errors).
    fn decode(key: &[u8], bytes: &[u8]) -> Result<Self, DecodeError>;
    /// The value written for this record: the current format, byte for byte what earlier
    /// binaries wrote for the same record.
    fn encode(&self) -> Vec<u8>;
}

/// Decodes a stored value of `T`'s kind.
pub fn decode<T: Record>(key: &[u8], bytes: &[u8]) -> Result<T, DecodeError> {
    T::decode(key, bytes)
}

/// Encodes a record as the store writes it.
pub fn encode<T: Record>(record: &T) -> Vec<u8> {
    record.encode()
}

/// Encodes a record and decodes it back, so nothing is written that a later read could not
/// decode: JSON has no NaN or infinity, and serde_json writes them as `null`, which a float
/// field then refuses (a demonstration whose rewards summed to -inf made its task unreadable).
/// The services bound every float before it gets here; this is the store's own guarantee.
pub fn encode_checked<T: Record>(record: &T) -> anyhow::Result<Vec<u8>> {
    let key = record.key();
    let bytes = record.encode();
    match T::decode(&key, &bytes) {
        Ok(_) => Ok(bytes),
        Err(e) => anyhow::bail!("refusing to store a record that would not decode: {e}"),
    }
}

fn error(kind: Kind, key: &[u8], problem: Problem) -> DecodeError {
    DecodeError {
        kind,
        key: keys::label(kind, key),
        problem,
    }
}

/// The `v` of a stored value, read before anything else of it.
fn format_version(kind: Kind, key: &[u8], bytes: &[u8]) -> Result<u32, DecodeError> {
    #[derive(serde::Deserialize)]
    struct Marker {
        v: u32,
    }
    serde_json::from_slice::<Marker>(bytes)
        .map(|m| m.v)
        .map_err(|e| error(kind, key, e.into()))
}

fn unknown(kind: Kind, key: &[u8], found: u32, reads: &'static str) -> DecodeError {
    error(kind, key, Problem::UnknownVersion { found, reads })
}

fn parse<T: DeserializeOwned>(kind: Kind, key: &[u8], bytes: &[u8]) -> Result<T, DecodeError> {
    serde_json::from_slice(bytes).map_err(|e| error(kind, key, e.into()))
}

fn to_json(stored: &impl Serialize) -> Vec<u8> {
    // Stored types are structs of strings, numbers, sequences and string-keyed maps, which
    // serde_json always encodes.
    serde_json::to_vec(stored).expect("a stored record encodes as JSON")
}

impl Record for SkillHead {
    const KIND: Kind = Kind::SkillHead;
    fn key(&self) -> Vec<u8> {
        keys::name(&self.name)
    }
    fn decode(key: &[u8], bytes: &[u8]) -> Result<Self, DecodeError> {
        match format_version(Self::KIND, key, bytes)? {
            1 => parse::<v1::SkillHead>(Self::KIND, key, bytes).map(Into::into),
            v => Err(unknown(Self::KIND, key, v, "v1")),
        }
    }
    fn encode(&self) -> Vec<u8> {
        to_json(&v1::SkillHead::from(self))
    }
}

/// A stored skill version as it is, `v` included (v1, or v2: the marker migration 2 put on
/// the versions whose weights it moved to blobs, the same shape), so a rewrite of one field
/// keeps the rest of the record as it was.
pub(super) fn stored_skill_version(
    key: &[u8],
    bytes: &[u8],
) -> Result<v1::SkillVersion, DecodeError> {
    let kind = Kind::SkillVersion;
    match format_version(kind, key, bytes)? {
        1 | 2 => parse(kind, key, bytes),
        v => Err(unknown(kind, key, v, "v1 and v2")),
    }
}

pub(super) fn encode_stored(stored: &impl Serialize) -> Vec<u8> {
    to_json(stored)
}

impl Record for SkillVersionRecord {
    const KIND: Kind = Kind::SkillVersion;
    fn key(&self) -> Vec<u8> {
        keys::numbered(&self.name, self.version)
    }
    fn decode(key: &[u8], bytes: &[u8]) -> Result<Self, DecodeError> {
        stored_skill_version(key, bytes).map(Into::into)
    }
    fn encode(&self) -> Vec<u8> {
        to_json(&v1::SkillVersion::from(self))
    }
}

impl Record for TaskRecord {
    const KIND: Kind = Kind::Task;
    fn key(&self) -> Vec<u8> {
        keys::name(&self.name)
    }
    fn decode(key: &[u8], bytes: &[u8]) -> Result<Self, DecodeError> {
        match format_version(Self::KIND, key, bytes)? {
            1 => parse::<v1::Task>(Self::KIND, key, bytes)?
                .try_into()
                .map_err(|e| error(Self::KIND, key, Problem::Invalid(e))),
            v => Err(unknown(Self::KIND, key, v, "v1")),
        }
    }
    fn encode(&self) -> Vec<u8> {
        to_json(&v1::Task::from(self))
    }
}

impl Record for DemoRecord {
    const KIND: Kind = Kind::Demo;
    fn key(&self) -> Vec<u8> {
        keys::demo(&self.task, self.id)
    }
    fn decode(key: &[u8], bytes: &[u8]) -> Result<Self, DecodeError> {
        match format_version(Self::KIND, key, bytes)? {
            1 => parse::<v1::Demo>(Self::KIND, key, bytes)?
                .try_into()
                .map_err(|e| error(Self::KIND, key, Problem::Invalid(e))),
            v => Err(unknown(Self::KIND, key, v, "v1")),
        }
    }
    fn encode(&self) -> Vec<u8> {
        to_json(&v1::Demo::from(self))
    }
}

impl Record for ControllerRecord {
    const KIND: Kind = Kind::Controller;
    fn key(&self) -> Vec<u8> {
        keys::numbered(&self.task, self.version)
    }
    fn decode(key: &[u8], bytes: &[u8]) -> Result<Self, DecodeError> {
        match format_version(Self::KIND, key, bytes)? {
            1 => parse::<v1::Controller>(Self::KIND, key, bytes).map(Into::into),
            v => Err(unknown(Self::KIND, key, v, "v1")),
        }
    }
    fn encode(&self) -> Vec<u8> {
        to_json(&v1::Controller::from(self))
    }
}

impl Record for JobRecord {
    const KIND: Kind = Kind::Job;
    fn key(&self) -> Vec<u8> {
        keys::job(self.id)
    }
    fn decode(key: &[u8], bytes: &[u8]) -> Result<Self, DecodeError> {
        match format_version(Self::KIND, key, bytes)? {
            1 => parse::<v1::Job>(Self::KIND, key, bytes).map(Into::into),
            v => Err(unknown(Self::KIND, key, v, "v1")),
        }
    }
    fn encode(&self) -> Vec<u8> {
        to_json(&v1::Job::from(self))
    }
}

impl Record for OutcomeRecord {
    const KIND: Kind = Kind::Outcome;
    fn key(&self) -> Vec<u8> {
        keys::numbered(&self.task, self.version)
    }
    fn decode(key: &[u8], bytes: &[u8]) -> Result<Self, DecodeError> {
        match format_version(Self::KIND, key, bytes)? {
            1 => parse::<v1::Outcome>(Self::KIND, key, bytes).map(Into::into),
            v => Err(unknown(Self::KIND, key, v, "v1")),
        }
    }
    fn encode(&self) -> Vec<u8> {
        to_json(&v1::Outcome::from(self))
    }
}

/// A blob of demonstration steps (a demonstration too long to keep inline): a JSON array of
/// v1 steps, the same as a v1 record's inline `steps`. It carries no marker of its own: a
/// later step format gets a new blob shape with one.
pub fn decode_demo_steps(bytes: &[u8]) -> Result<Vec<DemoStep>, String> {
    let steps: Vec<v1::Step> = serde_json::from_slice(bytes).map_err(|e| e.to_string())?;
    v1::steps_from_stored(steps)
}

/// The blob bytes of `steps` ([`decode_demo_steps`] reads them), decoded back before they are
/// returned (see [`encode_checked`]).
pub fn encode_demo_steps(steps: &[DemoStep]) -> anyhow::Result<Vec<u8>> {
    let bytes = to_json(&steps.iter().map(v1::Step::from).collect::<Vec<_>>());
    if let Err(e) = decode_demo_steps(&bytes) {
        anyhow::bail!("refusing to store demonstration steps that would not decode: {e}");
    }
    Ok(bytes)
}
