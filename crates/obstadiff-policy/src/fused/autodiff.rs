//! The fused ops on `Autodiff`: Mish, GroupNorm → activation and the convolutions are each one
//! node of the graph ([`record`]) whose backward ([`Handwritten`]) calls the inner backend's
//! backward kernels; those kernels and the optimiser's updates run on the inner backend,
//! untracked.

use std::fmt::Debug;

use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::tensor::FloatTensor;
use burn::backend::{Autodiff, AutodiffBackend, Backend};

use super::{AdamWStep, ConvSpec, FusedOps, GroupNormSpec};

/// A fused op's gradients: from its saved state and its output gradient, one per parent, in
/// the parents' order. `tracked[i]` says whether parent `i` takes one; a gradient returned for
/// a parent that does not is dropped.
type Grads<B, S, const N: usize> = fn(S, FloatTensor<B>, [bool; N]) -> [Option<FloatTensor<B>>; N];

/// The [`Backward`] of a fused op of `N` parents, its gradients from a [`Grads`] function.
#[derive(Debug)]
struct Handwritten<B: Backend, S, const N: usize>(Grads<B, S, N>);

impl<B, S, const N: usize> Backward<B, N> for Handwritten<B, S, N>
where
    B: Backend,
    S: Clone + Send + Debug + 'static,
{
    /// What the op saved in the forward, from which its gradients are recomputed.
    type State = S;

    fn backward(self, ops: Ops<S, N>, grads: &mut Gradients, _checkpointer: &mut Checkpointer) {
        let grad = grads.consume::<B>(&ops.node);
        let parents = ops.parents.map(|p| p.map(|n| n.id));
        let computed = (self.0)(ops.state, grad, parents.map(|id| id.is_some()));
        for (id, g) in parents.into_iter().zip(computed) {
            if let (Some(id), Some(g)) = (id, g) {
                grads.register::<B>(id, g);
            }
        }
    }
}

/// `forward(inputs, args)` as one compute-bound node of the graph whose parents are the
/// tensors `parents`, their primitives the `inputs` (`args`: the op's other arguments). Where
/// the graph tracks it, it keeps `save(&inputs, &args)` for `backward`.
fn record<B, C, A, S, const N: usize>(
    parents: [FloatTensor<Autodiff<B, C>>; N],
    args: A,
    save: impl FnOnce(&[FloatTensor<B>; N], &A) -> S,
    forward: impl FnOnce([FloatTensor<B>; N], A) -> FloatTensor<B>,
    backward: Grads<B, S, N>,
) -> FloatTensor<Autodiff<B, C>>
where
    B: Backend,
    C: CheckpointStrategy,
    S: Clone + Send + Debug + 'static,
{
    // The guards are taken before the primitives are moved out.
    let nodes = parents.each_ref().map(|t| t.node());
    let inputs = parents.map(|t| t.into_primitive());
    match Handwritten(backward)
        .prepare::<C>(nodes)
        .compute_bound()
        .stateful()
    {
        OpsKind::Tracked(prep) => {
            let state = save(&inputs, &args);
            prep.finish(state, forward(inputs, args))
        }
        OpsKind::UnTracked(prep) => prep.finish(forward(inputs, args)),
    }
}

/// A tuple of values of one type, mapped element by element (the inner backend's results to
/// autodiff tensors).
trait Each<T, U> {
    type Mapped;
    fn each(self, f: impl FnMut(T) -> U) -> Self::Mapped;
}

impl<T, U> Each<T, U> for (T, T) {
    type Mapped = (U, U);
    fn each(self, mut f: impl FnMut(T) -> U) -> (U, U) {
        (f(self.0), f(self.1))
    }
}

impl<T, U> Each<T, U> for (T, T, T) {
    type Mapped = (U, U, U);
    fn each(self, mut f: impl FnMut(T) -> U) -> (U, U, U) {
        (f(self.0), f(self.1), f(self.2))
    }
}

impl<B: Backend + FusedOps, C: CheckpointStrategy> FusedOps for Autodiff<B, C> {
    /// Saves the input, from which the backward recomputes the slope.
    fn mish(x: FloatTensor<Self>) -> FloatTensor<Self> {
        record::<B, C, _, _, _>(
            [x],
            (),
            |[x], _| x.clone(),
            |[x], _| B::mish(x),
            |x, grad, [tracked]| [tracked.then(|| B::mish_backward(x, grad))],
        )
    }

    /// Saves the inputs `x`, `γ`, `β`, from which the backward recomputes the statistics.
    fn group_norm_act(
        x: FloatTensor<Self>,
        gamma: FloatTensor<Self>,
        beta: FloatTensor<Self>,
        spec: GroupNormSpec,
    ) -> FloatTensor<Self> {
        record::<B, C, _, _, _>(
            [x, gamma, beta],
            spec,
            |inputs, &spec| (inputs.clone(), spec),
            |[x, gamma, beta], spec| B::group_norm_act(x, gamma, beta, spec),
            |([x, gamma, beta], spec), grad, _| {
                let (dx, dgamma, dbeta) = B::group_norm_act_backward(x, gamma, beta, grad, spec);
                [Some(dx), Some(dgamma), Some(dbeta)]
            },
        )
    }

    /// The inner backend's gradients as constants: not differentiable a second time
    /// (nothing here needs second derivatives).
    fn group_norm_act_backward(
        x: FloatTensor<Self>,
        gamma: FloatTensor<Self>,
        beta: FloatTensor<Self>,
        grad: FloatTensor<Self>,
        spec: GroupNormSpec,
    ) -> (FloatTensor<Self>, FloatTensor<Self>, FloatTensor<Self>) {
        let [x, gamma, beta, grad] = [x, gamma, beta, grad].map(|t| t.into_primitive());
        B::group_norm_act_backward(x, gamma, beta, grad, spec).each(Self::from_inner)
    }

    /// Saves the input (for the weight gradient) and the weight (for the input gradient).
    fn gemm_conv(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        bias: FloatTensor<Self>,
        spec: ConvSpec,
    ) -> FloatTensor<Self> {
        record::<B, C, _, _, _>(
            [x, weight, bias],
            spec,
            |[x, weight, _], &spec| (x.clone(), weight.clone(), spec),
            |[x, weight, bias], spec| B::gemm_conv(x, weight, bias, spec),
            |(x, weight, spec), grad, [x_tracked, weight_tracked, bias_tracked]| {
                // The first layer's input is data: no input gradient to compute.
                let dx = x_tracked.then(|| {
                    B::gemm_conv_input_backward(x.clone(), weight.clone(), grad.clone(), spec)
                });
                let (dw, db) = (weight_tracked || bias_tracked)
                    .then(|| B::gemm_conv_params_backward(x, weight, grad, spec))
                    .unzip();
                [dx, dw, db]
            },
        )
    }

    /// As [`FusedOps::group_norm_act_backward`]: constants, not differentiable again.
    fn gemm_conv_input_backward(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        grad: FloatTensor<Self>,
        spec: ConvSpec,
    ) -> FloatTensor<Self> {
        let [x, weight, grad] = [x, weight, grad].map(|t| t.into_primitive());
        Self::from_inner(B::gemm_conv_input_backward(x, weight, grad, spec))
    }

    /// As [`FusedOps::group_norm_act_backward`]: constants, not differentiable again.
    fn gemm_conv_params_backward(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        grad: FloatTensor<Self>,
        spec: ConvSpec,
    ) -> (FloatTensor<Self>, FloatTensor<Self>) {
        let [x, weight, grad] = [x, weight, grad].map(|t| t.into_primitive());
        B::gemm_conv_params_backward(x, weight, grad, spec).each(Self::from_inner)
    }

    /// Optimiser state, never tracked: computed on the inner backend.
    fn adamw_step(
        param: FloatTensor<Self>,
        grad: FloatTensor<Self>,
        moment_1: FloatTensor<Self>,
        moment_2: FloatTensor<Self>,
        step: AdamWStep,
    ) -> (FloatTensor<Self>, FloatTensor<Self>, FloatTensor<Self>) {
        let [param, grad, moment_1, moment_2] =
            [param, grad, moment_1, moment_2].map(|t| t.into_primitive());
        B::adamw_step(param, grad, moment_1, moment_2, step).each(Self::from_inner)
    }

    /// As [`FusedOps::adamw_step`]: computed on the inner backend.
    fn ema_blend(
        average: FloatTensor<Self>,
        current: FloatTensor<Self>,
        keep: f32,
        take: f32,
    ) -> FloatTensor<Self> {
        let [average, current] = [average, current].map(|t| t.into_primitive());
        Self::from_inner(B::ema_blend(average, current, keep, take))
    }
}
