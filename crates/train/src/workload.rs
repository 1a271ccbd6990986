//! The fixed entity-transformer workload of `shared/bench/torch_reference.py`,
//! built with our stack (tch), for a like-for-like speed comparison:
//! [B, 36, 7] → Linear(7, 64) + ReLU → 2 × {fused self-attention (4 heads, one
//! qkv projection) + residual + LayerNorm, FFN 64→128→64 + residual +
//! LayerNorm} → mean over entities → policy 64→64→20, value 64→64→1;
//! loss = cross-entropy + 0.5 · MSE; Adam lr 5e-4.

use std::time::Instant;

use serde::Serialize;
use tch::nn::{self, Module, OptimizerConfig};
use tch::{Device, Kind, Tensor};

const ENTITIES: i64 = 36;
const FEATURES: i64 = 7;
const DIM: i64 = 64;
const HEADS: i64 = 4;
const FFN: i64 = 128;
const ACTIONS: i64 = 20;

struct Block {
    qkv: nn::Linear,
    out: nn::Linear,
    norm1: nn::LayerNorm,
    ff1: nn::Linear,
    ff2: nn::Linear,
    norm2: nn::LayerNorm,
}

impl Block {
    fn new(p: &nn::Path) -> Self {
        Self {
            qkv: nn::linear(p / "qkv", DIM, 3 * DIM, Default::default()),
            out: nn::linear(p / "out", DIM, DIM, Default::default()),
            norm1: nn::layer_norm(p / "norm1", vec![DIM], Default::default()),
            ff1: nn::linear(p / "ff1", DIM, FFN, Default::default()),
            ff2: nn::linear(p / "ff2", FFN, DIM, Default::default()),
            norm2: nn::layer_norm(p / "norm2", vec![DIM], Default::default()),
        }
    }
    fn forward(&self, x: &Tensor) -> Tensor {
        let (b, t) = (x.size()[0], x.size()[1]);
        // `unbind`, as Python's `q, k, v = tensor` does: its backward is one stack, where
        // three `select`s would each scatter into a zero-filled gradient of the whole qkv.
        let qkv = self.qkv.forward(x).view([b, t, 3, HEADS, DIM / HEADS]).permute([2, 0, 3, 1, 4]).unbind(0);
        let (q, k, v) = (&qkv[0], &qkv[1], &qkv[2]);
        let a = Tensor::scaled_dot_product_attention(q, k, v, None::<Tensor>, 0.0, false, None, false).transpose(1, 2).reshape([b, t, DIM]);
        let x = self.norm1.forward(&(x + self.out.forward(&a)));
        self.norm2.forward(&(&x + self.ff2.forward(&self.ff1.forward(&x).relu())))
    }
}

struct Policy {
    embed: nn::Linear,
    blocks: Vec<Block>,
    pi1: nn::Linear,
    pi2: nn::Linear,
    v1: nn::Linear,
    v2: nn::Linear,
}

impl Policy {
    fn new(p: &nn::Path) -> Self {
        Self {
            embed: nn::linear(p / "embed", FEATURES, DIM, Default::default()),
            blocks: vec![Block::new(&(p / "b0")), Block::new(&(p / "b1"))],
            pi1: nn::linear(p / "pi1", DIM, DIM, Default::default()),
            pi2: nn::linear(p / "pi2", DIM, ACTIONS, Default::default()),
            v1: nn::linear(p / "v1", DIM, DIM, Default::default()),
            v2: nn::linear(p / "v2", DIM, 1, Default::default()),
        }
    }
    fn forward(&self, x: &Tensor) -> (Tensor, Tensor) {
        let mut h = self.embed.forward(x).relu();
        for b in &self.blocks {
            h = b.forward(&h);
        }
        let pooled = h.mean_dim(1, false, Kind::Float);
        (self.pi2.forward(&self.pi1.forward(&pooled).relu()), self.v2.forward(&self.v1.forward(&pooled).relu()))
    }
}

/// Medians in milliseconds, the same keys as torch_reference.py prints.
#[derive(Clone, Debug, Serialize)]
pub struct WorkloadTimes {
    pub framework: String,
    pub threads: i32,
    pub train_b256_ms: f64,
    pub train_b1024_ms: f64,
    pub infer_b1_ms: f64,
    pub infer_b16_ms: f64,
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// Runs the workload (`iters` timed training steps per batch size, 10× as
/// many inference calls), after warm-up, like the Python reference.
pub fn run(threads: i32, iters: usize) -> Result<WorkloadTimes, tch::TchError> {
    tch::set_num_threads(threads);
    let (vs, model) = hsam_policy::init::seeded(0, || {
        let vs = nn::VarStore::new(Device::Cpu);
        let model = Policy::new(&vs.root());
        (vs, model)
    });
    let mut opt = nn::Adam::default().build(&vs, 5e-4)?;
    let mut train = |b: i64| {
        let mut times = Vec::new();
        for i in 0..iters + 3 {
            let x = Tensor::randn([b, ENTITIES, FEATURES], (Kind::Float, Device::Cpu));
            let y = Tensor::randint(ACTIONS, [b], (Kind::Int64, Device::Cpu));
            let target = Tensor::randn([b, 1], (Kind::Float, Device::Cpu));
            let t0 = Instant::now();
            let (logits, value) = model.forward(&x);
            let loss = logits.cross_entropy_for_logits(&y) + value.mse_loss(&target, tch::Reduction::Mean) * 0.5;
            opt.zero_grad();
            loss.backward();
            opt.step();
            if i >= 3 {
                times.push(t0.elapsed().as_secs_f64() * 1e3);
            }
        }
        median(times)
    };
    let train_b256_ms = train(256);
    let train_b1024_ms = train(1024);
    let infer = |b: i64| {
        tch::no_grad(|| {
            let mut times = Vec::new();
            for i in 0..10 * iters + 20 {
                let x = Tensor::randn([b, ENTITIES, FEATURES], (Kind::Float, Device::Cpu));
                let t0 = Instant::now();
                let (logits, value) = model.forward(&x);
                let _: Vec<f32> = logits.view([-1]).try_into().unwrap_or_default();
                let _: Vec<f32> = value.view([-1]).try_into().unwrap_or_default();
                if i >= 20 {
                    times.push(t0.elapsed().as_secs_f64() * 1e3);
                }
            }
            median(times)
        })
    };
    Ok(WorkloadTimes {
        framework: "tch 0.24 (libtorch 2.11.0)".to_string(),
        threads,
        train_b256_ms,
        train_b1024_ms,
        infer_b1_ms: infer(1),
        infer_b16_ms: infer(16),
    })
}
