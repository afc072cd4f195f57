//! tanh for training: burn-autodiff's own tanh keeps the input and computes `tanh` again in
//! backward, so every activation pays glibc's `tanhf` twice. This op keeps the forward output
//! instead and builds the gradient from it in one pass, `grad · (1 − y·y)`: the same IEEE
//! operations burn's backward makes in four (`y·y`, negation, `+ 1`, `grad ·`), so gradients
//! and trained weights are bit-identical to burn's. The forward `tanh` itself is
//! `exact_tanh`: glibc's bits, vectorised.

use burn::backend::autodiff::checkpoint::{base::Checkpointer, strategy::NoCheckpointing};
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind, unary};
use burn::backend::ops::FloatTensorOps;
use burn::backend::{Autodiff, BackendTypes, Flex};
use burn::prelude::*;
use burn::tensor::DType;

use super::exact_tanh::tanh_in_place;

/// The backend behind `Device::flex().autodiff()` (no gradient checkpointing).
type FlexAd = Autodiff<Flex, NoCheckpointing>;

/// `tanh(x)`; on the flex autodiff device its backward reuses the output.
pub fn tanh<const D: usize>(x: Tensor<D>) -> Tensor<D> {
    if !x.device().is_autodiff() {
        return match x.clone().try_into_primitive::<Flex>() {
            Ok(t) => {
                drop(x); // so the storage is unique and the op works in place
                Tensor::from_primitive::<Flex>(flex_tanh(t))
            }
            Err(_) => x.tanh(),
        };
    }
    match x.clone().try_into_primitive::<FlexAd>() {
        Ok(t) => {
            drop(x);
            Tensor::from_primitive::<FlexAd>(tanh_saving_output(t))
        }
        // Another autodiff backend or checkpointing strategy: burn's own op.
        Err(_) => x.tanh(),
    }
}

/// Whether a flex tensor is f32 laid out plainly from the start of its storage.
fn plain_f32(t: &FlexPrimitive) -> bool {
    t.dtype() == DType::F32 && t.layout().is_contiguous() && t.layout().start_offset() == 0
}

/// Flex's `float_tanh`, in place where flex itself would work in place.
fn flex_tanh(mut t: FlexPrimitive) -> FlexPrimitive {
    if !(plain_f32(&t) && t.is_unique()) {
        return Flex::float_tanh(t);
    }
    let n = t.layout().num_elements();
    tanh_in_place(&mut t.storage_mut::<f32>()[..n]);
    t
}

/// `grad · (1 − y·y)` in one pass over `grad`'s storage where it can be written in place.
fn tanh_grad(grad: FlexPrimitive, y: FlexPrimitive) -> FlexPrimitive {
    let same_shape = grad.layout().shape() == y.layout().shape();
    if !(same_shape && plain_f32(&grad) && plain_f32(&y) && grad.is_unique()) {
        // Exactly burn-autodiff's float_tanh backward.
        let value = Flex::float_add_scalar(
            Flex::float_neg(Flex::float_powi_scalar(y, 2.into())),
            1f32.into(),
        );
        return Flex::float_mul(grad, value);
    }
    let mut grad = grad;
    let n = grad.layout().num_elements();
    let ys = &y.storage::<f32>()[..n];
    for (g, y) in grad.storage_mut::<f32>()[..n].iter_mut().zip(ys) {
        *g *= 1.0 - y * y;
    }
    grad
}

type Primitive = <FlexAd as BackendTypes>::FloatTensorPrimitive;
type FlexPrimitive = <Flex as BackendTypes>::FloatTensorPrimitive;

#[derive(Debug)]
struct TanhFromOutput;

impl Backward<Flex, 1> for TanhFromOutput {
    type State = FlexPrimitive;

    fn backward(self, ops: Ops<Self::State, 1>, grads: &mut Gradients, _: &mut Checkpointer) {
        let y = ops.state;
        unary::<Flex, _>(ops.parents, ops.node, grads, |grad| tanh_grad(grad, y));
    }
}

fn tanh_saving_output(x: Primitive) -> Primitive {
    match TanhFromOutput
        .prepare::<NoCheckpointing>([x.node()])
        .compute_bound()
        .stateful()
    {
        OpsKind::Tracked(prep) => {
            let y = flex_tanh(x.into_primitive());
            prep.finish(y.clone(), y)
        }
        OpsKind::UnTracked(prep) => prep.finish(flex_tanh(x.into_primitive())),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn bits(t: Tensor<2>) -> Vec<u32> {
        let v = t.into_data().try_into_vec::<f32>().unwrap();
        v.iter().map(|x| x.to_bits()).collect()
    }

    /// Same outputs and input gradients, bit for bit, as burn's tanh, through two layers.
    #[test]
    fn matches_burn_tanh_bit_for_bit() {
        let device = Device::flex().autodiff();
        // The training device takes the saving-output path, not the fallback.
        let probe = Tensor::<2>::zeros([1, 1], &device);
        assert!(probe.try_into_primitive::<FlexAd>().is_ok());
        let values: Vec<f32> = (0..24).map(|k| (k as f32 - 11.5) * 0.37).collect();
        let w: Vec<f32> = (0..24)
            .map(|k| ((k * 7 % 11) as f32 - 5.0) * 0.21)
            .collect();
        let run = |ours: bool| {
            let x = Tensor::<2>::from_data(TensorData::new(values.clone(), [4, 6]), &device)
                .require_grad();
            let w =
                Tensor::<2>::from_data(TensorData::new(w.clone(), [6, 4]), &device).require_grad();
            let act = |t: Tensor<2>| if ours { tanh(t) } else { t.tanh() };
            let y = act(act(x.clone()).matmul(w.clone()));
            let grads = y.clone().square().sum().backward();
            let gx = x.grad(&grads).unwrap();
            let gw = w.grad(&grads).unwrap();
            (bits(y.inner()), bits(gx), bits(gw))
        };
        assert_eq!(run(true), run(false));
    }

    #[test]
    fn plain_device_is_plain_tanh() {
        let x = Tensor::<2>::from_data(TensorData::new(vec![-2.0, 0.5], [1, 2]), &Device::flex());
        assert_eq!(bits(tanh(x.clone())), bits(x.tanh()));
    }
}
