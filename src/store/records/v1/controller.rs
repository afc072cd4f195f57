//! v1 controllers: a fitted FIRL controller's network, what it reads and its pinned pool.

use super::{Report, SkillRef, V, refs_from_stored, refs_to_stored};
use crate::learn::firl as domain_firl;
use crate::policy::LayerWeights;
use crate::records as domain;
use serde::{Deserialize, Serialize};

/// `controllers` tree: one immutable controller version of a task.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Controller {
    pub v: u32,
    pub task: String,
    pub version: u32,
    pub skills: Vec<SkillRef>,
    pub input: ControllerInput,
    pub hidden: Vec<usize>,
    pub layers: Vec<Layer>,
    pub selected_features: Vec<String>,
    pub final_loss: f64,
    pub matched_fraction: f64,
    pub epochs: u32,
    pub job_id: u64,
    pub created_ms: u64,
    /// Added after v1 shipped: absent in controllers fitted before firl kept fit reports.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub report: Option<Report>,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "kind")]
pub enum ControllerInput {
    Minimal {
        len: usize,
    },
    /// Controllers stored before `full` carried its length read the 147-value MiniGrid image.
    Full {
        #[serde(default = "image_len")]
        len: usize,
    },
    Features {
        indices: Vec<usize>,
        names: Vec<String>,
        scale: Vec<f32>,
    },
}

fn image_len() -> usize {
    147
}

/// One layer in PyTorch's `nn.Linear` layout: weight `[outputs, inputs]` row-major.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Layer {
    pub inputs: usize,
    pub outputs: usize,
    pub weight: Vec<f32>,
    pub bias: Vec<f32>,
}

impl From<Layer> for LayerWeights {
    fn from(l: Layer) -> Self {
        let Layer {
            inputs,
            outputs,
            weight,
            bias,
        } = l;
        LayerWeights {
            inputs,
            outputs,
            weight,
            bias,
        }
    }
}

impl From<&LayerWeights> for Layer {
    fn from(l: &LayerWeights) -> Self {
        let LayerWeights {
            inputs,
            outputs,
            weight,
            bias,
        } = l;
        Layer {
            inputs: *inputs,
            outputs: *outputs,
            weight: weight.clone(),
            bias: bias.clone(),
        }
    }
}

impl From<ControllerInput> for domain_firl::ControllerInput {
    fn from(i: ControllerInput) -> Self {
        match i {
            ControllerInput::Minimal { len } => Self::Minimal { len },
            ControllerInput::Full { len } => Self::Full { len },
            ControllerInput::Features {
                indices,
                names,
                scale,
            } => Self::Features {
                indices,
                names,
                scale,
            },
        }
    }
}

impl From<&domain_firl::ControllerInput> for ControllerInput {
    fn from(i: &domain_firl::ControllerInput) -> Self {
        use domain_firl::ControllerInput as D;
        match i {
            D::Minimal { len } => Self::Minimal { len: *len },
            D::Full { len } => Self::Full { len: *len },
            D::Features {
                indices,
                names,
                scale,
            } => Self::Features {
                indices: indices.clone(),
                names: names.clone(),
                scale: scale.clone(),
            },
        }
    }
}

impl From<Controller> for domain::ControllerRecord {
    fn from(c: Controller) -> Self {
        let Controller {
            v: _,
            task,
            version,
            skills,
            input,
            hidden,
            layers,
            selected_features,
            final_loss,
            matched_fraction,
            epochs,
            job_id,
            created_ms,
            report,
        } = c;
        domain::ControllerRecord {
            task,
            version,
            skills: refs_from_stored(skills),
            input: input.into(),
            hidden,
            layers: layers.into_iter().map(Into::into).collect(),
            selected_features,
            final_loss,
            matched_fraction,
            epochs,
            job_id,
            created_ms,
            report: report.map(Into::into),
        }
    }
}

impl From<&domain::ControllerRecord> for Controller {
    fn from(c: &domain::ControllerRecord) -> Self {
        let domain::ControllerRecord {
            task,
            version,
            skills,
            input,
            hidden,
            layers,
            selected_features,
            final_loss,
            matched_fraction,
            epochs,
            job_id,
            created_ms,
            report,
        } = c;
        Controller {
            v: V,
            task: task.clone(),
            version: *version,
            skills: refs_to_stored(skills),
            input: input.into(),
            hidden: hidden.clone(),
            layers: layers.iter().map(Layer::from).collect(),
            selected_features: selected_features.clone(),
            final_loss: *final_loss,
            matched_fraction: *matched_fraction,
            epochs: *epochs,
            job_id: *job_id,
            created_ms: *created_ms,
            report: report.as_ref().map(Report::from),
        }
    }
}
