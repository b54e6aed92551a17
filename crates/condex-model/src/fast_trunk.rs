//! The conv trunk for scoring on the kernels this CPU runs fastest, chosen at run time: bf16
//! on AMX tiles (`crate::amx_trunk`, Intel Xeons from Sapphire Rapids on), f32 on AVX2 and
//! FMA (`crate::avx2_trunk`, nearly every x86-64 CPU since 2015), or the f32 reference
//! kernels the network trains with (`crate::conv`, any CPU and candle's devices). A fast
//! trunk is a snapshot of the weights, one image at a time through the convolutions, then
//! fc3 (its columns reordered to the kernels' HWC features) and the pose stream in candle.

use crate::amx_trunk::AmxConvs;
use crate::avx2_trunk::{Avx2Convs, Lrn};
use crate::net::Normalization;
use candle_core::{Device, Module, Result, Tensor};
use candle_nn::Linear;
use serde::{Deserialize, Serialize};

/// The kernels the conv trunk scores on.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum TrunkKernel {
    /// f32 in candle and the `gemm` crate, the kernels training uses: any CPU, any device.
    Reference,
    /// f32 on AVX2 and FMA, one image in cache at a time: the same arithmetic as the
    /// reference in another order.
    Avx2,
    /// bf16 inputs and weights on AMX tiles, f32 sums: probabilities within about 1e-3.
    Amx,
}

impl TrunkKernel {
    /// Fastest first.
    pub const ALL: [TrunkKernel; 3] = [TrunkKernel::Amx, TrunkKernel::Avx2, TrunkKernel::Reference];

    pub fn name(self) -> &'static str {
        match self {
            TrunkKernel::Reference => "f32 reference (candle + gemm)",
            TrunkKernel::Avx2 => "f32 AVX2/FMA",
            TrunkKernel::Amx => "bf16 AMX tiles",
        }
    }

    /// Whether this CPU has the instructions the kernel needs.
    pub fn available(self) -> bool {
        match self {
            TrunkKernel::Reference => true,
            TrunkKernel::Avx2 => crate::avx2_trunk::available(),
            TrunkKernel::Amx => crate::amx::available(),
        }
    }

    /// The fastest kernel this CPU has.
    pub fn best_available() -> Self {
        Self::ALL.into_iter().find(|k| k.available()).unwrap_or(TrunkKernel::Reference)
    }
}

/// The weights [`FastTrunk::new`] takes, as the f32 trunk holds them.
pub struct TrunkWeights<'a> {
    pub convs: [(&'a Tensor, &'a Tensor); 4],
    pub fc3: &'a Linear,
    pub pc1: &'a Linear,
}

/// One conv layer's weights as the kernels pack them: weight [O, C, k, k] and bias [O]
/// (f32, row-major), with (O, C, k).
pub(crate) struct ConvWeights {
    pub(crate) weight: Vec<f32>,
    pub(crate) bias: Vec<f32>,
    pub(crate) shape: (usize, usize, usize),
}

impl ConvWeights {
    /// Whether four layers chain from one input channel, each reading the last's outputs.
    pub(crate) fn chain(convs: &[ConvWeights; 4]) -> bool {
        convs[0].shape.1 == 1 && convs.windows(2).all(|p| p[1].shape.1 == p[0].shape.0)
    }
}

enum Convs {
    Amx(Box<AmxConvs>),
    Avx2(Box<Avx2Convs>),
}

/// A snapshot of the trunk on a fast kernel: crops -> (image features, pose features).
pub struct FastTrunk {
    convs: Convs,
    filters: usize,
    normalization: Normalization,
    /// fc3 with its input columns reordered from the f32 trunk's CHW flattening to HWC.
    fc3: Linear,
    pc1: Linear,
}

impl FastTrunk {
    /// A snapshot of the trunk's weights on `kernel`; `None` where this CPU lacks it or the
    /// widths do not fit it (the reference trunk then serves), and always for
    /// [`TrunkKernel::Reference`].
    pub fn new(kernel: TrunkKernel, weights: &TrunkWeights, normalization: Normalization, lrn: Lrn) -> Result<Option<Self>> {
        if !kernel.available() || kernel == TrunkKernel::Reference {
            return Ok(None);
        }
        let mut convs = Vec::new();
        for (weight, bias) in weights.convs {
            let (o, c, k, k2) = weight.dims4()?;
            if k != k2 {
                return Ok(None);
            }
            convs.push(ConvWeights { weight: weight.flatten_all()?.to_vec1::<f32>()?, bias: bias.to_vec1::<f32>()?, shape: (o, c, k) });
        }
        let convs: [ConvWeights; 4] = convs.try_into().map_err(|_| candle_core::Error::Msg("four conv layers".into()))?;
        let filters = convs[3].shape.0;
        let convs = match kernel {
            TrunkKernel::Amx => AmxConvs::new(&convs, lrn).map(|c| Convs::Amx(Box::new(c))),
            TrunkKernel::Avx2 => Avx2Convs::new(&convs, lrn).map(|c| Convs::Avx2(Box::new(c))),
            TrunkKernel::Reference => None,
        };
        let Some(convs) = convs else { return Ok(None) };
        // fc3 weight [fc3, f * 64] with columns c * 64 + y * 8 + x -> (y * 8 + x) * f + c.
        let w3 = weights.fc3.weight();
        let (out, inp) = w3.dims2()?;
        if inp != filters * 64 {
            candle_core::bail!("fc3 reads {inp} features, the trunk gives {}", filters * 64);
        }
        let w3v: Vec<f32> = w3.flatten_all()?.to_vec1()?;
        let mut perm = vec![0f32; w3v.len()];
        for row in 0..out {
            for c in 0..filters {
                for yx in 0..64 {
                    perm[row * inp + yx * filters + c] = w3v[row * inp + c * 64 + yx];
                }
            }
        }
        // Copies: a `Var`'s storage is updated in place by the optimizer.
        let fc3 =
            Linear::new(Tensor::from_vec(perm, (out, inp), &Device::Cpu)?, weights.fc3.bias().map(|b| b.detach().copy()).transpose()?);
        let pc1 = Linear::new(weights.pc1.weight().detach().copy()?, weights.pc1.bias().map(|b| b.detach().copy()).transpose()?);
        Ok(Some(Self { convs, filters, normalization, fc3, pc1 }))
    }

    pub fn kernel(&self) -> TrunkKernel {
        match self.convs {
            Convs::Amx(_) => TrunkKernel::Amx,
            Convs::Avx2(_) => TrunkKernel::Avx2,
        }
    }

    /// The kernel and how each layer runs on it, in words.
    pub fn path(&self) -> String {
        match &self.convs {
            Convs::Amx(_) => format!("{}: the four convolutions as tile products, LRN and max-pool fused (AVX-512)", self.kernel().name()),
            Convs::Avx2(c) => format!("{}: {}", self.kernel().name(), c.paths()),
        }
    }

    /// Raw crops [N * 32 * 32] (meters) and depths [N] -> (image features [N, fc3], pose
    /// features [N, pose_fc]), as [`crate::GraspNet::features`] gives them.
    pub fn features(&self, crops: &[f32], depth_m: &[f32]) -> Result<(Tensor, Tensor)> {
        let n = depth_m.len();
        if crops.len() != n * 1024 {
            candle_core::bail!("{} trunk: {} crop values for {n} depths (32x32 each)", self.kernel().name(), crops.len());
        }
        let nz = &self.normalization;
        let normalize = (1.0 / nz.im_std, -nz.im_mean / nz.im_std);
        let mut flat = vec![0f32; n * self.filters * 64];
        match &self.convs {
            Convs::Amx(c) => c.flat_features(crops, normalize, &mut flat),
            Convs::Avx2(c) => c.flat_features(crops, normalize, &mut flat),
        }
        let x = Tensor::from_vec(flat, (n, self.filters * 64), &Device::Cpu)?;
        let h = self.fc3.forward(&x)?.relu()?;
        let z: Vec<f32> = depth_m.iter().map(|d| (d - nz.pose_mean) / nz.pose_std).collect();
        let p = self.pc1.forward(&Tensor::from_vec(z, (n, 1), &Device::Cpu)?)?.relu()?;
        Ok((h, p))
    }
}
