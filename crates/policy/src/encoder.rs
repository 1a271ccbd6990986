//! Spatial-temporal transformer (paper §IV-A): spatial multi-head attention
//! across entities per frame, temporal attention across the history per
//! entity, fused by cross-modal attention (spatial queries temporal and the
//! reverse, MulT-style) into one vector per vertex, X_ST.
//!
//! Masking: keys of padded / out-of-range entities (and frames) get an
//! additive −1e9, so they receive no attention weight; outputs of masked
//! queries are set to zero. A query whose keys are all masked (an entity
//! absent in every frame) attends uniformly to zeros and is zeroed after, so
//! no NaN can appear.

use tch::nn::{self, Module};
use tch::{Kind, Tensor};

use crate::batch::ObsBatch;
use crate::config::PolicyConfig;
use crate::features::{HUMAN_WIDTH, POI_WIDTH, Scaled};

const MASKED: f64 = -1e9;

/// Orthogonal-initialised linear layer (gain as given, zero bias).
pub fn linear(vs: nn::Path, i: i64, o: i64, gain: f64) -> nn::Linear {
    nn::linear(vs, i, o, nn::LinearConfig { ws_init: nn::Init::Orthogonal { gain }, bs_init: Some(nn::Init::Const(0.0)), bias: true })
}

/// Multi-head attention on `Tensor::scaled_dot_product_attention` (fused).
#[derive(Debug)]
pub struct MultiHead {
    q: nn::Linear,
    k: nn::Linear,
    v: nn::Linear,
    o: nn::Linear,
    heads: i64,
}

impl MultiHead {
    pub fn new(vs: &nn::Path, d: i64, heads: i64) -> Self {
        let g = 1.0;
        Self {
            q: linear(vs / "q", d, d, g),
            k: linear(vs / "k", d, d, g),
            v: linear(vs / "v", d, d, g),
            o: linear(vs / "o", d, d, g),
            heads,
        }
    }

    /// Per-head queries `[B, h, Lq, dh]`, keys and values `[B, h, Lk, dh]`,
    /// and the additive key mask `[B, 1, 1, Lk]`.
    fn project(&self, query: &Tensor, context: &Tensor, key_valid: &Tensor) -> (Tensor, Tensor, Tensor, Tensor) {
        let (b, lq, d) = query.size3().unwrap_or((0, 0, 0));
        let lk = context.size()[1];
        let dh = d / self.heads;
        let split = |x: Tensor, l: i64| x.view([b, l, self.heads, dh]).transpose(1, 2);
        let bias = key_valid.logical_not().to_kind(Kind::Float).multiply_scalar(MASKED).view([b, 1, 1, lk]);
        (split(self.q.forward(query), lq), split(self.k.forward(context), lk), split(self.v.forward(context), lk), bias)
    }

    /// The attention weights that [`MultiHead::forward`] applies, written
    /// out (diagnostics and tests; the forward uses the fused kernel).
    ///
    /// # Shapes
    /// as `forward` → `[B, heads, Lq, Lk]`.
    pub fn weights(&self, query: &Tensor, context: &Tensor, key_valid: &Tensor) -> Tensor {
        let (q, k, _, bias) = self.project(query, context, key_valid);
        let dh = q.size()[3];
        (q.matmul(&k.transpose(-2, -1)) / (dh as f64).sqrt() + bias).softmax(-1, Kind::Float)
    }

    /// # Shapes
    /// `query`: `[B, Lq, d]`, `context`: `[B, Lk, d]`, `key_valid`: `[B, Lk]`
    /// (bool) → `[B, Lq, d]`.
    pub fn forward(&self, query: &Tensor, context: &Tensor, key_valid: &Tensor) -> Tensor {
        let (b, lq, d) = query.size3().unwrap_or((0, 0, 0));
        let (q, k, v, bias) = self.project(query, context, key_valid);
        let a = Tensor::scaled_dot_product_attention(&q, &k, &v, Some(bias), 0.0, false, None, false);
        self.o.forward(&a.transpose(1, 2).reshape([b, lq, d]))
    }
}

/// Post-norm transformer block: attention then feed-forward, each residual.
#[derive(Debug)]
pub struct Block {
    attn: MultiHead,
    ln1: nn::LayerNorm,
    ff1: nn::Linear,
    ff2: nn::Linear,
    ln2: nn::LayerNorm,
}

impl Block {
    pub fn new(vs: &nn::Path, d: i64, heads: i64, ffn: i64) -> Self {
        Self {
            attn: MultiHead::new(&(vs / "attn"), d, heads),
            ln1: nn::layer_norm(vs / "ln1", vec![d], Default::default()),
            ff1: linear(vs / "ff1", d, ffn, 2f64.sqrt()),
            ff2: linear(vs / "ff2", ffn, d, 1.0),
            ln2: nn::layer_norm(vs / "ln2", vec![d], Default::default()),
        }
    }

    /// Attention weights of this block's attention (see [`MultiHead::weights`]).
    pub fn attention_weights(&self, x: &Tensor, valid: &Tensor) -> Tensor {
        self.attn.weights(x, x, valid)
    }

    /// # Shapes
    /// `x`: `[B, L, d]`, `valid`: `[B, L]` → `[B, L, d]` (masked rows zero).
    pub fn forward(&self, x: &Tensor, valid: &Tensor) -> Tensor {
        let x = self.ln1.forward(&(x + self.attn.forward(x, x, valid)));
        let x = self.ln2.forward(&(&x + self.ff2.forward(&self.ff1.forward(&x).relu())));
        x * valid.unsqueeze(-1).to_kind(Kind::Float)
    }
}

/// The spatial-temporal encoder.
#[derive(Debug)]
pub struct SpatialTemporal {
    embed_robot: nn::Linear,
    embed_human: nn::Linear,
    embed_poi: nn::Linear,
    frame_embedding: Tensor,
    spatial: Vec<Block>,
    temporal: Vec<Block>,
    s_from_t: MultiHead,
    t_from_s: MultiHead,
    fuse: nn::Linear,
    ln: nn::LayerNorm,
}

impl SpatialTemporal {
    pub fn new(vs: &nn::Path, cfg: &PolicyConfig, robot_features: i64, history: i64) -> Self {
        let d = cfg.d_model;
        let g = 2f64.sqrt();
        Self {
            embed_robot: linear(vs / "embed_robot", robot_features, d, g),
            embed_human: linear(vs / "embed_human", HUMAN_WIDTH, d, g),
            embed_poi: linear(vs / "embed_poi", POI_WIDTH, d, g),
            frame_embedding: vs.var("frame_embedding", &[history, d], nn::Init::Randn { mean: 0.0, stdev: 0.02 }),
            spatial: (0..cfg.spatial_layers).map(|i| Block::new(&(vs / format!("spatial{i}")), d, cfg.heads, cfg.ffn)).collect(),
            temporal: (0..cfg.temporal_layers).map(|i| Block::new(&(vs / format!("temporal{i}")), d, cfg.heads, cfg.ffn)).collect(),
            s_from_t: MultiHead::new(&(vs / "s_from_t"), d, cfg.heads),
            t_from_s: MultiHead::new(&(vs / "t_from_s"), d, cfg.heads),
            fuse: linear(vs / "fuse", 2 * d, d, 1.0),
            ln: nn::layer_norm(vs / "ln", vec![d], Default::default()),
        }
    }

    /// Tokens `[B, H, N, d]` and their validity `[B, H, N]`.
    fn tokens(&self, batch: &ObsBatch, x: &Scaled) -> (Tensor, Tensor) {
        let size = x.robots.size();
        let (b, h) = (size[0], size[1]);
        let p = x.pois.size()[1];
        // POIs are static and repeated over frames.
        let pois = self.embed_poi.forward(&x.pois).unsqueeze(1).expand([b, h, p, -1], false);
        let tokens = Tensor::cat(&[self.embed_robot.forward(&x.robots), self.embed_human.forward(&x.humans), pois], 2);
        let d = tokens.size()[3];
        let tokens = tokens + self.frame_embedding.view([1, h, 1, d]);
        let valid = Tensor::cat(
            &[batch.robot_mask.shallow_clone(), batch.human_mask.shallow_clone(), batch.poi_mask.unsqueeze(1).expand([b, h, p], false)],
            2,
        );
        (tokens, valid)
    }

    /// The first spatial block's attention weights at the current frame:
    /// `[B, heads, N, N]` (queries × keys) and the key validity `[B, N]`.
    pub fn first_spatial_attention(&self, batch: &ObsBatch, x: &Scaled) -> Option<(Tensor, Tensor)> {
        let (tokens, valid) = self.tokens(batch, x);
        let h = tokens.size()[1];
        let (now, valid_now) = (tokens.select(1, h - 1), valid.select(1, h - 1));
        self.spatial.first().map(|blk| (blk.attention_weights(&now, &valid_now), valid_now))
    }

    /// # Shapes
    /// batch (masks, see [`ObsBatch`]) and its scaled features `x` → X_ST
    /// `[B, N, d]` with N = R + M + P, rows of entities invalid in the
    /// current frame zero.
    pub fn forward(&self, batch: &ObsBatch, x: &Scaled) -> Tensor {
        let (tokens, valid) = self.tokens(batch, x);
        let size = tokens.size();
        let (b, h, n, d) = (size[0], size[1], size[2], size[3]);

        // Spatial: across entities, per frame.
        let mut xs = tokens.reshape([b * h, n, d]);
        let vs_ = valid.reshape([b * h, n]);
        for blk in &self.spatial {
            xs = blk.forward(&xs, &vs_);
        }
        let xs = xs.view([b, h, n, d]);
        // Temporal: across frames, per entity.
        let mut xt = tokens.permute([0, 2, 1, 3]).reshape([b * n, h, d]);
        let vt = valid.permute([0, 2, 1]).reshape([b * n, h]);
        for blk in &self.temporal {
            xt = blk.forward(&xt, &vt);
        }
        // Cross-modal: the current spatial feature queries the entity's
        // temporal sequence and the current temporal feature its spatial one.
        let xs_seq = xs.permute([0, 2, 1, 3]).reshape([b * n, h, d]);
        let s_now = xs_seq.narrow(1, h - 1, 1);
        let t_now = xt.narrow(1, h - 1, 1);
        let s_t = self.s_from_t.forward(&s_now, &xt, &vt);
        let t_s = self.t_from_s.forward(&t_now, &xs_seq, &vt);
        let fused = self.ln.forward(&self.fuse.forward(&Tensor::cat(&[s_t + s_now, t_s + t_now], -1))).view([b, n, d]);
        let now_valid = valid.select(1, h - 1).unsqueeze(-1).to_kind(Kind::Float);
        fused * now_valid
    }
}
