//! What a skill reads: its observation spec (kind, shape, declared normalisation), a client's
//! values decoded once into a typed [`Observation`], and the encoding of that observation
//! into network inputs by each skill's spec.
//!
//! The path from the wire to the network is: `values: &[f32]` → [`InputLayout::decode`]
//! (validated once, against what the pool's skills read) → [`ObservationSpec::encode`] per
//! skill (its normalisation `(x − offset) / scale`, clamped to `±clip` when it declares a
//! bound) → the network.
//!
//! One file (~590 lines): the observation spec, its validation against every field, and the
//! decoding it validates for, so a rule and the check of it stay side by side.

use crate::env::memory::{MEMORY_LEN, MEMORY_PER_COLOR, MemoryInputs, UNSEEN_LEN};
use crate::env::{Episode, OBS_LEN, OBS_MAX};
use serde::{Deserialize, Serialize};

/// Dimensions of a skill's observation shape (images are 3, batched video 5).
pub const MAX_SHAPE_DIMS: usize = 8;

/// Largest unseen-cell count a client may send (a 64×64 room).
const MAX_UNSEEN_COUNT: f32 = 4096.0;
/// Largest door-memory offset a client may send, in cells.
const MAX_MEMORY_OFFSET: f32 = 31.0;

/// The kinds of observation the service knows how to validate.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(from = "String", into = "String")]
pub enum ObservationKind {
    /// MiniGrid's 7×7×3 egocentric image, flattened in C order: integers 0..=255.
    Minigrid,
    /// The image followed by the 24 raw door-memory values (`env::memory`).
    MinigridDoorMemory,
    /// The image, the door memory and the 4 raw unseen-cell counts.
    MinigridUnseenCells,
    /// Any finite float vector of the spec's shape (flattened in C order).
    Box,
}

impl ObservationKind {
    pub const ALL: [ObservationKind; 4] = [
        ObservationKind::Minigrid,
        ObservationKind::MinigridDoorMemory,
        ObservationKind::MinigridUnseenCells,
        ObservationKind::Box,
    ];

    pub fn name(self) -> &'static str {
        match self {
            ObservationKind::Minigrid => "minigrid-egocentric",
            ObservationKind::MinigridDoorMemory => "minigrid-egocentric+door-memory",
            ObservationKind::MinigridUnseenCells => "minigrid-egocentric+door-memory+unseen-cells",
            ObservationKind::Box => "box",
        }
    }

    /// The kind named `name` (`""` is `box`), or `None`.
    pub fn parse(name: &str) -> Option<ObservationKind> {
        if name.is_empty() {
            return Some(ObservationKind::Box);
        }
        ObservationKind::ALL.into_iter().find(|k| k.name() == name)
    }

    /// What the kind reads of the agent's record after the MiniGrid image (`None` for box).
    pub fn memory(self) -> Option<MemoryInputs> {
        match self {
            ObservationKind::Minigrid => Some(MemoryInputs::None),
            ObservationKind::MinigridDoorMemory => Some(MemoryInputs::Doors),
            ObservationKind::MinigridUnseenCells => Some(MemoryInputs::DoorsAndUnseen),
            ObservationKind::Box => None,
        }
    }
}

/// Records written before the kind was an enum may hold any name ("custom", an environment's
/// id): those were free-form float vectors, so they read as `box`.
impl From<String> for ObservationKind {
    fn from(name: String) -> Self {
        ObservationKind::parse(&name).unwrap_or(ObservationKind::Box)
    }
}

impl From<ObservationKind> for String {
    fn from(kind: ObservationKind) -> Self {
        kind.name().to_string()
    }
}

impl std::fmt::Display for ObservationKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// What a skill reads and how its network expects it normalised.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ObservationSpec {
    pub kind: ObservationKind,
    pub shape: Vec<usize>,
    /// Value `k` is divided by `scale[k % scale.len()]` (after subtracting the offset).
    pub scale: Vec<f32>,
    /// Value `k` has `offset[k % offset.len()]` subtracted first; empty: no offset.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub offset: Vec<f32>,
    /// Each normalised value is clamped to `[-clip, clip]` (Stable-Baselines3's
    /// `VecNormalize` `clip_obs`); `None`: not clamped.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub clip: Option<f32>,
}

impl ObservationSpec {
    /// MiniGrid's image, each value divided by its channel's maximum (10, 5, 2), as firl's
    /// own skills read it.
    pub fn minigrid() -> ObservationSpec {
        ObservationSpec {
            kind: ObservationKind::Minigrid,
            shape: vec![7, 7, 3],
            scale: OBS_MAX.to_vec(),
            offset: Vec::new(),
            clip: None,
        }
    }

    /// The MiniGrid image followed by the episode's door memory (`env::memory`): 147 + 24
    /// values, the image scaled by MiniGrid's maxima and the memory by `MEMORY_SCALE`.
    pub fn minigrid_with_door_memory() -> ObservationSpec {
        ObservationSpec::with_memory(MemoryInputs::Doors)
    }

    /// The MiniGrid image, the door memory and the unseen-cell counts (`env::memory`):
    /// 147 + 24 + 4 values, the counts divided by `UNSEEN_SCALE`.
    pub fn minigrid_with_unseen_cells() -> ObservationSpec {
        ObservationSpec::with_memory(MemoryInputs::DoorsAndUnseen)
    }

    /// The spec of firl's skills that read `memory` after the image.
    pub fn with_memory(memory: MemoryInputs) -> ObservationSpec {
        use crate::env::memory::{MEMORY_SCALE, UNSEEN_SCALE};
        let kind = match memory {
            MemoryInputs::None => return ObservationSpec::minigrid(),
            MemoryInputs::Doors => ObservationKind::MinigridDoorMemory,
            MemoryInputs::DoorsAndUnseen => ObservationKind::MinigridUnseenCells,
        };
        let image = OBS_MAX.iter().cycle().take(OBS_LEN);
        let doors = MEMORY_SCALE.iter().cycle().take(MEMORY_LEN);
        let unseen = std::iter::repeat_n(&UNSEEN_SCALE, memory.len() - MEMORY_LEN);
        ObservationSpec {
            kind,
            shape: vec![OBS_LEN + memory.len()],
            scale: image.chain(doors).chain(unseen).copied().collect(),
            offset: Vec::new(),
            clip: None,
        }
    }

    /// A float vector of `len` values read as they are.
    pub fn float_box(len: usize) -> ObservationSpec {
        ObservationSpec {
            kind: ObservationKind::Box,
            shape: vec![len],
            scale: vec![1.0],
            offset: Vec::new(),
            clip: None,
        }
    }

    /// What skills with this spec read of the agent's record after the image (`None` for
    /// the image only and for box observations).
    pub fn memory(&self) -> MemoryInputs {
        self.kind.memory().unwrap_or_default()
    }

    /// Whether skills with this spec read the door memory (and maybe more) after the image.
    pub fn reads_door_memory(&self) -> bool {
        self.memory() != MemoryInputs::None
    }

    /// The raw values a client sends for this spec.
    pub fn layout(&self) -> InputLayout {
        match self.kind.memory() {
            Some(memory) => InputLayout::Grid(memory),
            None => InputLayout::Vector(self.len()),
        }
    }

    pub fn len(&self) -> usize {
        self.shape.iter().product()
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Checks the spec on its own: the shape, the normalisation, and for MiniGrid kinds the
    /// shape they fix (the image alone may declare another scale, e.g. `[1]` for a policy
    /// trained on raw values; the kinds with memory fix their scale too).
    pub fn validate(&self) -> Result<(), String> {
        if self.shape.is_empty() || self.shape.contains(&0) {
            return Err("shape: needs at least one dimension, none zero".into());
        }
        if self.shape.len() > MAX_SHAPE_DIMS {
            return Err(format!(
                "shape: {} dimensions; at most {MAX_SHAPE_DIMS}",
                self.shape.len()
            ));
        }
        if self.len() > 1 << 20 {
            return Err(format!("shape: {} values exceed 2^20", self.len()));
        }
        if self.scale.is_empty() || self.scale.len() > self.len() {
            return Err(format!(
                "scale: {} divisors for {} values (1 to {})",
                self.scale.len(),
                self.len(),
                self.len()
            ));
        }
        // Divisors between 1e-9 and 1e9 in magnitude keep a scaled value finite.
        if let Some(k) = self
            .scale
            .iter()
            .position(|s| !(1.0 / super::MAX_ABS_VALUE..=super::MAX_ABS_VALUE).contains(&s.abs()))
        {
            return Err(format!(
                "scale[{k}]: {} must be finite, with magnitude in [1e-9, 1e9]",
                self.scale[k]
            ));
        }
        if self.offset.len() > self.len() {
            return Err(format!(
                "offset: {} values for {} inputs",
                self.offset.len(),
                self.len()
            ));
        }
        if let Some(k) = super::first_out_of_range(&self.offset, super::MAX_ABS_VALUE) {
            return Err(format!(
                "offset[{k}]: {} is not finite or beyond ±1e9",
                self.offset[k]
            ));
        }
        if let Some(c) = self.clip
            && !(c > 0.0 && super::within(c, super::MAX_ABS_VALUE))
        {
            return Err(format!(
                "clip: {c} must be finite, positive and at most 1e9 (0: not clamped)"
            ));
        }
        match self.kind.memory() {
            None => Ok(()),
            Some(MemoryInputs::None) if self.len() != OBS_LEN => Err(format!(
                "shape: kind {} reads {OBS_LEN} values ([7, 7, 3]), not {:?}",
                self.kind, self.shape
            )),
            Some(MemoryInputs::None) => Ok(()),
            Some(memory) => {
                let fixed = ObservationSpec::with_memory(memory);
                if self.len() != fixed.len()
                    || self.scale != fixed.scale
                    || !self.offset.is_empty()
                    || self.clip.is_some()
                {
                    return Err(format!(
                        "kind {} fixes its shape [{}] and scale (leave scale, offset and clip empty)",
                        self.kind,
                        fixed.len()
                    ));
                }
                Ok(())
            }
        }
    }

    /// Writes the network input for `obs` (decoded by a layout this spec fits, see
    /// [`InputLayout::fits`]): each raw value `x_k` becomes `(x_k − offset_k) / scale_k`,
    /// then clamped to `[−clip, clip]` when the spec declares a bound. All in f32, as the
    /// network reads it.
    pub fn encode(&self, obs: &Observation, out: &mut [f32]) {
        assert_eq!(out.len(), self.len(), "one input per value the spec reads");
        match obs {
            Observation::Grid {
                image,
                door_memory,
                unseen_cells,
            } => {
                let memory = self.memory();
                let doors = door_memory.as_ref().map_or(&[][..], |m| &m[..]);
                let unseen = unseen_cells.as_ref().map_or(&[][..], |m| &m[..]);
                let extra = doors.iter().chain(unseen).take(memory.len());
                let raw = image
                    .iter()
                    .map(|&v| f32::from(v))
                    .chain(extra.map(|&v| v as f32));
                self.normalise(raw, out);
            }
            Observation::Vector(values) => self.normalise(values.iter().copied(), out),
        }
    }

    fn normalise(&self, raw: impl Iterator<Item = f32>, out: &mut [f32]) {
        let mut written = 0;
        for (k, (x, o)) in raw.zip(out.iter_mut()).enumerate() {
            let shifted = if self.offset.is_empty() {
                x
            } else {
                x - self.offset[k % self.offset.len()]
            };
            let scaled = shifted / self.scale[k % self.scale.len()];
            // max/min rather than clamp, which panics on a bound `validate` would refuse.
            *o = match self.clip {
                Some(c) => scaled.max(-c).min(c),
                None => scaled,
            };
            written += 1;
        }
        assert_eq!(
            written,
            self.len(),
            "the observation holds what the spec reads"
        );
    }

    /// Writes the network input for `episode`'s current state (grid kinds only).
    pub fn write_scaled(&self, episode: &Episode, out: &mut [f32]) {
        let mut raw = [0u8; OBS_LEN];
        episode.observe_into(&mut raw);
        // Firl's own specs (the memory kinds fix theirs) take the training path's scaling.
        let firl_scaling = match self.kind {
            ObservationKind::Minigrid => {
                self.scale == OBS_MAX && self.offset.is_empty() && self.clip.is_none()
            }
            ObservationKind::MinigridDoorMemory | ObservationKind::MinigridUnseenCells => true,
            ObservationKind::Box => panic!("a box observation has no grid episode"),
        };
        if firl_scaling {
            crate::env::vec_env::scale_obs(&raw, &mut out[..OBS_LEN]);
            self.memory().write_scaled(episode, &mut out[OBS_LEN..]);
        } else {
            let obs = Observation::from_episode(episode, self.memory());
            self.encode(&obs, out);
        }
    }
}

/// The raw values clients send for a pool: MiniGrid's image and the agent's record after it
/// (as much as the pool's skills read), or a float vector of one length.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum InputLayout {
    Grid(MemoryInputs),
    Vector(usize),
}

impl InputLayout {
    /// The layout that serves skills of both layouts, or `None` when none does.
    pub fn join(self, other: InputLayout) -> Option<InputLayout> {
        match (self, other) {
            (InputLayout::Grid(a), InputLayout::Grid(b)) => {
                Some(InputLayout::Grid(if a.len() >= b.len() { a } else { b }))
            }
            (InputLayout::Vector(a), InputLayout::Vector(b)) if a == b => Some(self),
            _ => None,
        }
    }

    /// Whether observations decoded by this layout serve a skill reading `spec`.
    pub fn fits(self, spec: &ObservationSpec) -> bool {
        self.join(spec.layout()) == Some(self)
    }

    /// What a client sends, in words.
    pub fn describe(self) -> String {
        match self {
            InputLayout::Grid(MemoryInputs::None) => {
                format!("{OBS_LEN} MiniGrid image values (integers 0..=255)")
            }
            InputLayout::Grid(MemoryInputs::Doors) => format!(
                "{} values: the {OBS_LEN} image values, then the {MEMORY_LEN} raw door-memory values",
                OBS_LEN + MEMORY_LEN
            ),
            InputLayout::Grid(MemoryInputs::DoorsAndUnseen) => format!(
                "{} values: the {OBS_LEN} image values, then the {MEMORY_LEN} raw door-memory values and the {UNSEEN_LEN} unseen-cell counts",
                OBS_LEN + MEMORY_LEN + UNSEEN_LEN
            ),
            InputLayout::Vector(n) => format!("{n} finite floats"),
        }
    }

    /// Decodes and checks a client's values. Grid layouts take 147, 171 or 175 values (the
    /// image, then the door memory, then the unseen-cell counts) and need at least what the
    /// layout reads (more is kept, so a demonstration still serves skills that read it
    /// later); vectors take exactly their length. Errors name `field` and the index.
    pub fn decode(self, field: &str, values: &[f32]) -> Result<Observation, String> {
        match self {
            InputLayout::Vector(n) => {
                if values.len() != n {
                    return Err(format!(
                        "{field}: {} values, the pool's skills read {n}",
                        values.len()
                    ));
                }
                if let Some(i) = super::first_out_of_range(values, super::MAX_ABS_VALUE) {
                    return Err(format!(
                        "{field}[{i}]: {} is not finite or beyond ±{:e}",
                        values[i],
                        super::MAX_ABS_VALUE
                    ));
                }
                Ok(Observation::Vector(values.to_vec()))
            }
            InputLayout::Grid(memory) => {
                let obs = decode_grid(field, values)?;
                if let Observation::Grid {
                    door_memory,
                    unseen_cells,
                    ..
                } = &obs
                {
                    let sent = door_memory.map_or(0, |_| MEMORY_LEN)
                        + unseen_cells.map_or(0, |_| UNSEEN_LEN);
                    if sent < memory.len() {
                        return Err(format!(
                            "{field}: {} values; the pool's skills read more: send {}",
                            values.len(),
                            self.describe()
                        ));
                    }
                }
                Ok(obs)
            }
        }
    }
}

/// An observation decoded from a client's values (or recorded from an episode).
// The grid variant holds its values inline (≈ 270 bytes): boxing it would cost an allocation
// per observation on the acting path, which decodes one per request.
#[allow(clippy::large_enum_variant)]
#[derive(Clone, Debug, PartialEq)]
pub enum Observation {
    /// MiniGrid's image and, when known, the agent's record after it (raw values).
    Grid {
        image: [u8; OBS_LEN],
        door_memory: Option<[i32; MEMORY_LEN]>,
        unseen_cells: Option<[i32; UNSEEN_LEN]>,
    },
    /// A float vector.
    Vector(Vec<f32>),
}

impl Observation {
    /// The image alone.
    pub fn image(image: [u8; OBS_LEN]) -> Observation {
        Observation::Grid {
            image,
            door_memory: None,
            unseen_cells: None,
        }
    }

    /// `episode`'s current observation with the record `memory` reads.
    pub fn from_episode(episode: &Episode, memory: MemoryInputs) -> Observation {
        let raw = memory.raw(episode);
        Observation::Grid {
            image: episode.observe(),
            door_memory: raw.get(..MEMORY_LEN).map(|m| m.try_into().expect("24")),
            unseen_cells: raw.get(MEMORY_LEN..).map(|m| m.try_into().expect("4")),
        }
    }

    /// `episode`'s observation with everything it records (for demonstrations).
    pub fn from_episode_full(episode: &Episode) -> Observation {
        Observation::from_episode(episode, MemoryInputs::DoorsAndUnseen)
    }

    /// The MiniGrid image, if this is a grid observation.
    pub fn grid_image(&self) -> Option<&[u8; OBS_LEN]> {
        match self {
            Observation::Grid { image, .. } => Some(image),
            Observation::Vector(_) => None,
        }
    }

    /// The values as a client sends them (the counts only travel after the door memory).
    pub fn to_values(&self) -> Vec<f32> {
        match self {
            Observation::Grid {
                image,
                door_memory,
                unseen_cells,
            } => {
                let mut out: Vec<f32> = image.iter().map(|&v| f32::from(v)).collect();
                if let Some(m) = door_memory {
                    out.extend(m.iter().map(|&v| v as f32));
                    if let Some(u) = unseen_cells {
                        out.extend(u.iter().map(|&v| v as f32));
                    }
                }
                out
            }
            Observation::Vector(v) => v.clone(),
        }
    }

    /// The layout this observation was decoded by, at its widest.
    pub fn layout(&self) -> InputLayout {
        match self {
            Observation::Grid {
                door_memory,
                unseen_cells,
                ..
            } => InputLayout::Grid(match (door_memory, unseen_cells) {
                (Some(_), Some(_)) => MemoryInputs::DoorsAndUnseen,
                (Some(_), None) => MemoryInputs::Doors,
                _ => MemoryInputs::None,
            }),
            Observation::Vector(v) => InputLayout::Vector(v.len()),
        }
    }
}

/// 147 image values, 147 + 24 (image, then door memory: per colour known and open as 0/1,
/// the offsets ahead and right as integers of at most 31 cells) or 147 + 24 + 4 (then the
/// unseen-cell counts, whole numbers of at most 4096).
fn decode_grid(field: &str, values: &[f32]) -> Result<Observation, String> {
    let with_memory = OBS_LEN + MEMORY_LEN;
    let with_unseen = with_memory + UNSEEN_LEN;
    if ![OBS_LEN, with_memory, with_unseen].contains(&values.len()) {
        return Err(format!(
            "{field}: {} values, expected {OBS_LEN} (the MiniGrid image), {with_memory} (the image, then the door memory) or {with_unseen} (then the unseen-cell counts)",
            values.len()
        ));
    }
    let mut image = [0u8; OBS_LEN];
    for (i, (&v, o)) in values.iter().zip(image.iter_mut()).enumerate() {
        if !v.is_finite() || !(0.0..=255.0).contains(&v) || v.fract() != 0.0 {
            return Err(format!(
                "{field}[{i}]: {v} is not a MiniGrid value (an integer 0..=255)"
            ));
        }
        *o = v as u8;
    }
    let whole = |v: f32| v.is_finite() && v.fract() == 0.0;
    let mut door_memory = None;
    if values.len() >= with_memory {
        let mut memory = [0i32; MEMORY_LEN];
        for (j, m) in memory.iter_mut().enumerate() {
            let k = OBS_LEN + j;
            let v = values[k];
            let flag = j % MEMORY_PER_COLOR < 2;
            let ok = whole(v)
                && if flag {
                    v == 0.0 || v == 1.0
                } else {
                    v.abs() <= MAX_MEMORY_OFFSET
                };
            if !ok {
                return Err(format!(
                    "{field}[{k}]: {v} is not a door-memory value ({})",
                    if flag {
                        "known and open are 0 or 1"
                    } else {
                        "offsets are integers of at most 31 cells"
                    }
                ));
            }
            *m = v as i32;
        }
        door_memory = Some(memory);
    }
    let mut unseen_cells = None;
    if values.len() == with_unseen {
        let mut counts = [0i32; UNSEEN_LEN];
        for (j, c) in counts.iter_mut().enumerate() {
            let k = with_memory + j;
            let v = values[k];
            if !(whole(v) && (0.0..=MAX_UNSEEN_COUNT).contains(&v)) {
                return Err(format!(
                    "{field}[{k}]: {v} is not an unseen-cell count (a whole number from 0 to 4096)"
                ));
            }
            *c = v as i32;
        }
        unseen_cells = Some(counts);
    }
    Ok(Observation::Grid {
        image,
        door_memory,
        unseen_cells,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::{TaskSpec, vec_env::scale_obs};

    #[test]
    fn kinds_round_trip_and_unknown_names_read_as_box() {
        for kind in ObservationKind::ALL {
            let json = serde_json::to_string(&kind).unwrap();
            assert_eq!(
                serde_json::from_str::<ObservationKind>(&json).unwrap(),
                kind
            );
        }
        let old: ObservationKind = serde_json::from_str("\"custom\"").unwrap();
        assert_eq!(old, ObservationKind::Box);
        assert_eq!(ObservationKind::parse("cartpole"), None);
    }

    #[test]
    fn box_encoding_applies_offset_then_scale() {
        let spec = ObservationSpec {
            kind: ObservationKind::Box,
            shape: vec![4],
            scale: vec![2.0, 4.0],
            offset: vec![1.0],
            clip: None,
        };
        spec.validate().unwrap();
        let obs = InputLayout::Vector(4)
            .decode("o", &[3.0, 5.0, -1.0, 1.0])
            .unwrap();
        let mut out = [0.0; 4];
        spec.encode(&obs, &mut out);
        // (3-1)/2, (5-1)/4, (-1-1)/2, (1-1)/4
        assert_eq!(out, [1.0, 1.0, -1.0, 0.0]);
        let identity = ObservationSpec::float_box(4);
        identity.encode(&obs, &mut out);
        assert_eq!(out, [3.0, 5.0, -1.0, 1.0]);
        // A bound clamps after normalising: (3-1)/0.5 = 4 and (-1-1)/0.5 = -4 reach ±1.5.
        let clipped = ObservationSpec {
            scale: vec![0.5, 4.0],
            clip: Some(1.5),
            ..spec
        };
        clipped.validate().unwrap();
        clipped.encode(&obs, &mut out);
        assert_eq!(out, [1.5, 1.0, -1.5, 0.0]);
    }

    #[test]
    fn grid_encoding_matches_the_training_inputs_bit_for_bit() {
        let task = TaskSpec::open_doors(vec![
            crate::env::Color::Red,
            crate::env::Color::Blue,
            crate::env::Color::Yellow,
        ]);
        let mut ep = task.generate(7);
        for spec in [
            ObservationSpec::minigrid(),
            ObservationSpec::minigrid_with_door_memory(),
            ObservationSpec::minigrid_with_unseen_cells(),
        ] {
            let obs = Observation::from_episode_full(&ep);
            let (mut a, mut b) = (vec![0.0; spec.len()], vec![0.0; spec.len()]);
            spec.encode(&obs, &mut a);
            spec.write_scaled(&ep, &mut b);
            assert_eq!(a, b, "{}", spec.kind);
            let decoded = spec.layout().decode("o", &obs.to_values()).unwrap();
            let mut c = vec![0.0; spec.len()];
            spec.encode(&decoded, &mut c);
            assert_eq!(a, c);
            ep.step(crate::env::Action::Forward);
        }
        // A policy trained on raw values declares scale [1]: nothing is divided.
        let raw = ObservationSpec {
            scale: vec![1.0],
            ..ObservationSpec::minigrid()
        };
        raw.validate().unwrap();
        let obs = Observation::from_episode_full(&ep);
        let mut out = vec![0.0; OBS_LEN];
        raw.encode(&obs, &mut out);
        let image = obs.grid_image().unwrap();
        assert!(out.iter().zip(image).all(|(&o, &i)| o == f32::from(i)));
        let mut scaled = vec![0.0; OBS_LEN];
        scale_obs(image, &mut scaled);
        assert_ne!(out, scaled);
    }

    #[test]
    fn specs_are_checked() {
        let mut spec = ObservationSpec::float_box(3);
        spec.scale = vec![0.0];
        assert!(spec.validate().unwrap_err().contains("scale[0]"));
        spec.scale = vec![1.0; 4];
        assert!(spec.validate().unwrap_err().contains("scale"));
        spec.scale = vec![1.0];
        for bad in [-1.0, 0.0, f32::NAN, f32::INFINITY, 2e9] {
            spec.clip = Some(bad);
            assert!(spec.validate().unwrap_err().starts_with("clip: "), "{bad}");
        }
        spec.clip = Some(10.0);
        spec.validate().unwrap();
        let clipped_memory = ObservationSpec {
            clip: Some(10.0),
            ..ObservationSpec::minigrid_with_unseen_cells()
        };
        assert!(clipped_memory.validate().unwrap_err().contains("fixes"));
        let wrong = ObservationSpec {
            shape: vec![100],
            ..ObservationSpec::minigrid()
        };
        assert!(wrong.validate().unwrap_err().contains("147"));
        let memory = ObservationSpec {
            scale: vec![1.0],
            ..ObservationSpec::minigrid_with_door_memory()
        };
        assert!(memory.validate().unwrap_err().contains("fixes"));
        for m in [
            MemoryInputs::None,
            MemoryInputs::Doors,
            MemoryInputs::DoorsAndUnseen,
        ] {
            ObservationSpec::with_memory(m).validate().unwrap();
        }
    }

    #[test]
    fn layouts_decode_and_join() {
        let grid = InputLayout::Grid(MemoryInputs::Doors);
        let err = grid.decode("observation", &[0.0; OBS_LEN]).unwrap_err();
        assert!(err.contains("171"), "{err}");
        let mut values = vec![0.0; OBS_LEN + MEMORY_LEN + UNSEEN_LEN];
        assert!(grid.decode("o", &values).is_ok());
        values[3] = 2.5;
        assert!(grid.decode("o", &values).unwrap_err().starts_with("o[3]"));
        values[3] = 0.0;
        values[OBS_LEN] = 2.0;
        assert!(grid.decode("o", &values).unwrap_err().contains("o[147]"));
        let v = InputLayout::Vector(2);
        assert!(
            v.decode("o", &[1.0, f32::NAN])
                .unwrap_err()
                .contains("o[1]")
        );
        assert!(v.decode("o", &[1.0]).unwrap_err().contains("read 2"));
        assert_eq!(InputLayout::Grid(MemoryInputs::None).join(grid), Some(grid));
        assert_eq!(v.join(grid), None);
        assert_eq!(v.join(InputLayout::Vector(3)), None);
        assert!(grid.fits(&ObservationSpec::minigrid()));
        assert!(
            !InputLayout::Grid(MemoryInputs::None)
                .fits(&ObservationSpec::minigrid_with_door_memory())
        );
    }
}
