//! IGML, the meta-learning baseline: the GQ-CNN meta-trained with MAML, as the paper adapts
//! IGML to depth input.
//!
//! **First-order MAML (FOMAML), inner loop over the head.** candle's backward pass gives no
//! gradients of gradients, so second-order MAML is out; of the first-order choices FOMAML is
//! the one that adapts on the context alone and is scored on the targets, as the paper's
//! protocol is. The inner loop takes `igml.inner_steps` of plain SGD (`igml.inner_lr`) on the
//! context trials' cross-entropy over the head (fc4, fc5); the conv trunk, fc3 and the pose
//! stream are meta-learned in the outer loop only (as ANIL, Raghu et al. 2020, found works as
//! well as adapting every layer). Adapting the trunk would cost a trunk pass per inner step and
//! per planned frame; adapting the head costs two small matrix products per step, so the
//! baseline runs in the cell's time budget like ConDex does.
//!
//! At K = 0 the adapted head is the meta-learned one: IGML is then a plain GQ-CNN.

use crate::config::IgmlConfig;
use candle_core::{Result, Tensor, Var};

/// fc4 and fc5: weights [out, in] and biases [out], as candle-nn's `Linear` stores them.
#[derive(Clone)]
pub struct HeadParams {
    pub w4: Tensor,
    pub b4: Tensor,
    pub w5: Tensor,
    pub b5: Tensor,
}

impl HeadParams {
    /// Logits [N, 2] of features [N, fc3] and pose features [N, pose_fc].
    pub fn logits(&self, f: &Tensor, p: &Tensor) -> Result<Tensor> {
        let x = Tensor::cat(&[f, p], 1)?;
        let h = x.matmul(&self.w4.t()?)?.broadcast_add(&self.b4)?.relu()?;
        h.matmul(&self.w5.t()?)?.broadcast_add(&self.b5)
    }

    /// The same values, cut from every gradient graph.
    pub fn detached(&self) -> HeadParams {
        HeadParams { w4: self.w4.detach(), b4: self.b4.detach(), w5: self.w5.detach(), b5: self.b5.detach() }
    }

    /// The same values as fresh variables (the adapted weights whose gradients FOMAML takes).
    pub fn to_vars(&self) -> Result<[Var; 4]> {
        Ok([
            Var::from_tensor(&self.w4.detach())?,
            Var::from_tensor(&self.b4.detach())?,
            Var::from_tensor(&self.w5.detach())?,
            Var::from_tensor(&self.b5.detach())?,
        ])
    }

    pub fn from_vars(vars: &[Var; 4]) -> HeadParams {
        HeadParams {
            w4: vars[0].as_tensor().clone(),
            b4: vars[1].as_tensor().clone(),
            w5: vars[2].as_tensor().clone(),
            b5: vars[3].as_tensor().clone(),
        }
    }

    /// The four tensors, in the order of [`HeadParams::to_vars`].
    pub fn tensors(&self) -> [&Tensor; 4] {
        [&self.w4, &self.b4, &self.w5, &self.b5]
    }
}

/// The head adapted to context trials: `cfg.inner_steps` SGD steps on their cross-entropy,
/// from `start`. Features [K, fc3], pose features [K, pose_fc] and labels [K] (u32, 0 or 1);
/// the features are detached, so nothing flows back into the trunk (first order). With no
/// context trials the head is `start`, detached.
pub fn adapt_head(start: &HeadParams, f: &Tensor, p: &Tensor, labels: &Tensor, cfg: &IgmlConfig) -> Result<HeadParams> {
    if f.dim(0)? == 0 {
        return Ok(start.detached());
    }
    let (f, p) = (f.detach(), p.detach());
    let mut head = start.detached();
    for _ in 0..cfg.inner_steps {
        let vars = head.to_vars()?;
        let loss = candle_nn::loss::cross_entropy(&HeadParams::from_vars(&vars).logits(&f, &p)?, labels)?;
        let grads = loss.backward()?;
        let step = |v: &Var| -> Result<Tensor> {
            match grads.get(v.as_tensor()) {
                Some(g) => v.as_tensor().sub(&g.affine(cfg.inner_lr, 0.0)?),
                None => Ok(v.as_tensor().detach()),
            }
        };
        head = HeadParams { w4: step(&vars[0])?, b4: step(&vars[1])?, w5: step(&vars[2])?, b5: step(&vars[3])? }.detached();
    }
    Ok(head)
}
