//! Spatial-temporal transformer (paper §IV-A): spatial multi-head attention
//! across entities per frame, temporal attention across the history per
//! entity, fused by cross-modal attention (spatial queries temporal and the
//! reverse, MulT-style) into one vector per vertex, X_ST.
//!
//! POIs do not move. With `poi_tokens = "static"` (opt-in) they are not
//! repeated over the history: every frame's spatial attention reads their
//! keys and values (projected once per sample), they query it at the
//! current frame only, and their temporal and cross-modal sequences have one
//! frame. `"history"` (the default) runs them through every frame as the
//! paper writes it; with a one-frame history the two are the same
//! computation (tested).
//!
//! Masking: keys of padded / out-of-range entities (and frames) get an
//! additive −1e9, so they receive no attention weight; outputs of masked
//! queries are set to zero. A query whose keys are all masked (an entity
//! absent in every frame) attends uniformly to zeros and is zeroed after, so
//! no NaN can appear.

use tch::nn::{self, Module};
use tch::{Kind, Tensor};

use crate::batch::ObsBatch;
use crate::config::{PoiTokens, PolicyConfig, Precision};
use crate::features::{HUMAN_WIDTH, POI_WIDTH, Scaled};

const MASKED: f64 = -1e9;

/// Orthogonal-initialised linear layer (gain as given, zero bias).
pub fn linear(vs: nn::Path, i: i64, o: i64, gain: f64) -> nn::Linear {
    nn::linear(vs, i, o, nn::LinearConfig { ws_init: nn::Init::Orthogonal { gain }, bs_init: Some(nn::Init::Const(0.0)), bias: true })
}

/// A linear layer computed at the configured precision: under `bf16` the
/// input and the (fp32) weights are cast to bfloat16 for the product (fp32
/// accumulation, AMX where the CPU has it) and the output comes back as
/// fp32; gradients reach the fp32 weights through the casts. (Activations
/// kept in bfloat16 end to end were measured 2x slower on this CPU: its
/// element-wise bf16 kernels convert internally.)
#[derive(Debug)]
pub struct Dense {
    lin: nn::Linear,
    precision: Precision,
}

impl Dense {
    pub fn new(vs: nn::Path, i: i64, o: i64, gain: f64, precision: Precision) -> Self {
        Self { lin: linear(vs, i, o, gain), precision }
    }

    pub fn forward(&self, x: &Tensor) -> Tensor {
        match self.precision {
            Precision::Fp32 => counted_linear(&self.lin, x),
            Precision::Bf16 => {
                let b = self.lin.bs.as_ref().map(|b| b.to_kind(Kind::BFloat16));
                let out = x.to_kind(Kind::BFloat16).linear(&self.lin.ws.to_kind(Kind::BFloat16), b.as_ref()).to_kind(Kind::Float);
                crate::profile::flops::product(&out, self.lin.ws.size()[1]);
                out
            }
        }
    }
}

/// `lin` applied to `x`, its product counted ([`crate::profile::flops`]).
pub fn counted_linear(lin: &nn::Linear, x: &Tensor) -> Tensor {
    let out = x.apply(lin);
    crate::profile::flops::product(&out, lin.ws.size()[1]);
    out
}

/// `x` `[.., L, d]` with the rows of invalid entities (`valid` `[.., L]`) zeroed.
fn mask_rows(x: &Tensor, valid: &Tensor) -> Tensor {
    x * valid.unsqueeze(-1).to_kind(x.kind())
}

/// Multi-head attention on `Tensor::scaled_dot_product_attention` (fused).
#[derive(Debug)]
pub struct MultiHead {
    q: Dense,
    k: Dense,
    v: Dense,
    o: Dense,
    heads: i64,
}

/// Keys and values split into heads: `[B, heads, L, d / heads]` each.
#[derive(Debug)]
pub struct KeysValues {
    pub k: Tensor,
    pub v: Tensor,
}

impl KeysValues {
    /// Keys of `self` then of `other` (same batch and heads).
    fn cat(&self, other: &KeysValues) -> KeysValues {
        KeysValues { k: Tensor::cat(&[&self.k, &other.k], 2), v: Tensor::cat(&[&self.v, &other.v], 2) }
    }

    /// Batch rows `[B·H, ..]` viewed as `[B, H, ..]`, one frame `h` taken: `[B, ..]`.
    fn frame(&self, b: i64, frames: i64, h: i64) -> KeysValues {
        let pick = |t: &Tensor| {
            let s = t.size();
            t.view([b, frames, s[1], s[2], s[3]]).select(1, h)
        };
        KeysValues { k: pick(&self.k), v: pick(&self.v) }
    }

    /// `[B, ..]` repeated for each of `frames` frames: `[B·frames, ..]`.
    fn repeat_frames(&self, frames: i64) -> KeysValues {
        let rep = |t: &Tensor| {
            let s = t.size();
            t.unsqueeze(1).expand([s[0], frames, s[1], s[2], s[3]], false).reshape([s[0] * frames, s[1], s[2], s[3]])
        };
        KeysValues { k: rep(&self.k), v: rep(&self.v) }
    }
}

impl MultiHead {
    pub fn new(vs: &nn::Path, d: i64, heads: i64, precision: Precision) -> Self {
        let g = 1.0;
        Self {
            q: Dense::new(vs / "q", d, d, g, precision),
            k: Dense::new(vs / "k", d, d, g, precision),
            v: Dense::new(vs / "v", d, d, g, precision),
            o: Dense::new(vs / "o", d, d, g, precision),
            heads,
        }
    }

    /// `[B, L, d]` → `[B, heads, L, d / heads]`.
    fn split(&self, x: Tensor) -> Tensor {
        let (b, l, d) = x.size3().unwrap_or((0, 0, 0));
        x.view([b, l, self.heads, d / self.heads]).transpose(1, 2)
    }

    /// Projected keys and values of `context` `[B, L, d]`.
    pub fn keys_values(&self, context: &Tensor) -> KeysValues {
        KeysValues { k: self.split(self.k.forward(context)), v: self.split(self.v.forward(context)) }
    }

    /// The additive key mask `[B, 1, 1, Lk]` of `key_valid` `[B, Lk]`, of kind `kind`.
    fn key_bias(key_valid: &Tensor, kind: Kind) -> Tensor {
        let s = key_valid.size();
        key_valid.logical_not().to_kind(kind).multiply_scalar(MASKED).view([s[0], 1, 1, s[1]])
    }

    /// The attention weights that [`MultiHead::forward`] applies, written
    /// out (diagnostics and tests; the forward uses the fused kernel).
    ///
    /// # Shapes
    /// as `forward` → `[B, heads, Lq, Lk]`.
    pub fn weights(&self, query: &Tensor, context: &Tensor, key_valid: &Tensor) -> Tensor {
        let q = self.split(self.q.forward(query));
        let kv = self.keys_values(context);
        let dh = q.size()[3];
        (q.matmul(&kv.k.transpose(-2, -1)) / (dh as f64).sqrt() + Self::key_bias(key_valid, q.kind())).softmax(-1, Kind::Float)
    }

    /// `query` `[B, Lq, d]` attends to projected keys and values with
    /// validity `key_valid` `[B, Lk]` → `[B, Lq, d]`.
    pub fn attend(&self, query: &Tensor, kv: &KeysValues, key_valid: &Tensor) -> Tensor {
        let (b, lq, d) = query.size3().unwrap_or((0, 0, 0));
        let q = self.split(self.q.forward(query));
        let bias = Self::key_bias(key_valid, q.kind());
        let a = Tensor::scaled_dot_product_attention(&q, &kv.k, &kv.v, Some(bias), 0.0, false, None, false);
        crate::profile::flops::attention(&q, kv.k.size()[2], &a);
        self.o.forward(&a.transpose(1, 2).reshape([b, lq, d]))
    }

    /// # Shapes
    /// `query`: `[B, Lq, d]`, `context`: `[B, Lk, d]`, `key_valid`: `[B, Lk]`
    /// (bool) → `[B, Lq, d]`.
    pub fn forward(&self, query: &Tensor, context: &Tensor, key_valid: &Tensor) -> Tensor {
        self.attend(query, &self.keys_values(context), key_valid)
    }
}

/// Post-norm transformer block: attention then feed-forward, each residual.
#[derive(Debug)]
pub struct Block {
    attn: MultiHead,
    ln1: nn::LayerNorm,
    ff1: Dense,
    ff2: Dense,
    ln2: nn::LayerNorm,
}

impl Block {
    pub fn new(vs: &nn::Path, d: i64, heads: i64, ffn: i64, precision: Precision) -> Self {
        Self {
            attn: MultiHead::new(&(vs / "attn"), d, heads, precision),
            ln1: nn::layer_norm(vs / "ln1", vec![d], Default::default()),
            ff1: Dense::new(vs / "ff1", d, ffn, 2f64.sqrt(), precision),
            ff2: Dense::new(vs / "ff2", ffn, d, 1.0, precision),
            ln2: nn::layer_norm(vs / "ln2", vec![d], Default::default()),
        }
    }

    /// Attention weights of this block's attention (see [`MultiHead::weights`]).
    pub fn attention_weights(&self, x: &Tensor, valid: &Tensor) -> Tensor {
        self.attn.weights(x, x, valid)
    }

    /// Projected keys and values of `x` for this block's attention.
    pub fn keys_values(&self, x: &Tensor) -> KeysValues {
        self.attn.keys_values(x)
    }

    /// The block on queries `x` `[B, Lq, d]` (validity `valid` `[B, Lq]`)
    /// attending to `kv` (validity `key_valid` `[B, Lk]`) → `[B, Lq, d]`,
    /// masked rows zero.
    pub fn forward_with(&self, x: &Tensor, valid: &Tensor, kv: &KeysValues, key_valid: &Tensor) -> Tensor {
        let x = self.ln1.forward(&(x + self.attn.attend(x, kv, key_valid)));
        let x = self.ln2.forward(&(&x + self.ff2.forward(&self.ff1.forward(&x).relu())));
        mask_rows(&x, valid)
    }

    /// Self-attention block.
    ///
    /// # Shapes
    /// `x`: `[B, L, d]`, `valid`: `[B, L]` → `[B, L, d]` (masked rows zero).
    pub fn forward(&self, x: &Tensor, valid: &Tensor) -> Tensor {
        self.forward_with(x, valid, &self.keys_values(x), valid)
    }
}

/// The spatial-temporal encoder.
#[derive(Debug)]
pub struct SpatialTemporal {
    embed_robot: Dense,
    embed_human: Dense,
    embed_poi: Dense,
    frame_embedding: Tensor,
    spatial: Vec<Block>,
    temporal: Vec<Block>,
    s_from_t: MultiHead,
    t_from_s: MultiHead,
    fuse: Dense,
    ln: nn::LayerNorm,
    poi_tokens: PoiTokens,
}

impl SpatialTemporal {
    pub fn new(vs: &nn::Path, cfg: &PolicyConfig, robot_features: i64, history: i64) -> Self {
        let d = cfg.d_model;
        let g = 2f64.sqrt();
        let pr = cfg.precision;
        Self {
            embed_robot: Dense::new(vs / "embed_robot", robot_features, d, g, pr),
            embed_human: Dense::new(vs / "embed_human", HUMAN_WIDTH, d, g, pr),
            embed_poi: Dense::new(vs / "embed_poi", POI_WIDTH, d, g, pr),
            frame_embedding: vs.var("frame_embedding", &[history, d], nn::Init::Randn { mean: 0.0, stdev: 0.02 }),
            spatial: (0..cfg.spatial_layers).map(|i| Block::new(&(vs / format!("spatial{i}")), d, cfg.heads, cfg.ffn, pr)).collect(),
            temporal: (0..cfg.temporal_layers).map(|i| Block::new(&(vs / format!("temporal{i}")), d, cfg.heads, cfg.ffn, pr)).collect(),
            s_from_t: MultiHead::new(&(vs / "s_from_t"), d, cfg.heads, pr),
            t_from_s: MultiHead::new(&(vs / "t_from_s"), d, cfg.heads, pr),
            fuse: Dense::new(vs / "fuse", 2 * d, d, 1.0, pr),
            ln: nn::layer_norm(vs / "ln", vec![d], Default::default()),
            poi_tokens: cfg.poi_tokens,
        }
    }

    /// Robot and pedestrian tokens `[B, H, R + M, d]` (frame embedding
    /// added) and their validity `[B, H, R + M]`.
    fn moving_tokens(&self, batch: &ObsBatch, x: &Scaled) -> (Tensor, Tensor) {
        let (h, d) = (x.robots.size()[1], self.frame_embedding.size()[1]);
        let tokens = Tensor::cat(&[self.embed_robot.forward(&x.robots), self.embed_human.forward(&x.humans)], 2);
        let valid = Tensor::cat(&[&batch.robot_mask, &batch.human_mask], 2);
        let frames = self.frame_embedding.to_kind(tokens.kind());
        (tokens + frames.view([1, h, 1, d]), valid)
    }

    /// POI tokens `[B, P, d]` with the current frame's embedding.
    fn poi_tokens_now(&self, x: &Scaled) -> Tensor {
        let (h, d) = (x.robots.size()[1], self.frame_embedding.size()[1]);
        let pois = self.embed_poi.forward(&x.pois);
        let frame = self.frame_embedding.select(0, h - 1).to_kind(pois.kind());
        pois + frame.view([1, 1, d])
    }

    /// Every entity's tokens over the history `[B, H, N, d]` (POIs repeated,
    /// each frame's embedding added) and their validity `[B, H, N]`.
    fn tokens(&self, batch: &ObsBatch, x: &Scaled) -> (Tensor, Tensor) {
        let size = x.robots.size();
        let (b, h) = (size[0], size[1]);
        let p = x.pois.size()[1];
        let d = self.frame_embedding.size()[1];
        let (moving, moving_valid) = self.moving_tokens(batch, x);
        let pois = self.embed_poi.forward(&x.pois).unsqueeze(1);
        let pois = &pois + self.frame_embedding.to_kind(pois.kind()).view([1, h, 1, d]);
        let tokens = Tensor::cat(&[moving, pois], 2);
        let valid = Tensor::cat(&[moving_valid, batch.poi_mask.unsqueeze(1).expand([b, h, p], false)], 2);
        (tokens, valid)
    }

    /// The first spatial block's attention weights at the current frame:
    /// `[B, heads, N, N]` (queries × keys) and the key validity `[B, N]`
    /// (the same under both POI-token modes).
    pub fn first_spatial_attention(&self, batch: &ObsBatch, x: &Scaled) -> Option<(Tensor, Tensor)> {
        let (tokens, valid) = self.tokens(batch, x);
        let h = tokens.size()[1];
        let (now, valid_now) = (tokens.select(1, h - 1), valid.select(1, h - 1));
        self.spatial.first().map(|blk| (blk.attention_weights(&now, &valid_now), valid_now))
    }

    /// Temporal blocks over sequences `[B', L, d]` with validity `[B', L]`.
    fn temporal(&self, mut xt: Tensor, vt: &Tensor) -> Tensor {
        for blk in &self.temporal {
            xt = blk.forward(&xt, vt);
        }
        xt
    }

    /// Cross-modal fusion: each sequence's current spatial feature queries
    /// its temporal sequence and the current temporal feature its spatial
    /// one. `xs`, `xt`: `[B', L, d]` (the current frame last), `vt`: `[B', L]` → `[B', d]`.
    fn fuse(&self, xs: &Tensor, xt: &Tensor, vt: &Tensor) -> Tensor {
        let l = xs.size()[1];
        let s_now = xs.narrow(1, l - 1, 1);
        let t_now = xt.narrow(1, l - 1, 1);
        let s_t = self.s_from_t.forward(&s_now, xt, vt);
        let t_s = self.t_from_s.forward(&t_now, xs, vt);
        self.ln.forward(&self.fuse.forward(&Tensor::cat(&[s_t + s_now, t_s + t_now], -1))).squeeze_dim(1)
    }

    /// # Shapes
    /// batch (masks, see [`ObsBatch`]) and its scaled features `x` → X_ST
    /// `[B, N, d]` with N = R + M + P, rows of entities invalid in the
    /// current frame zero.
    pub fn forward(&self, batch: &ObsBatch, x: &Scaled) -> Tensor {
        match self.poi_tokens {
            PoiTokens::History => self.forward_history(batch, x),
            PoiTokens::Static => self.forward_static(batch, x),
        }
    }

    /// Every entity through every frame (the paper as written).
    fn forward_history(&self, batch: &ObsBatch, x: &Scaled) -> Tensor {
        let (tokens, valid) = self.tokens(batch, x);
        let size = tokens.size();
        let (b, h, n, d) = (size[0], size[1], size[2], size[3]);
        // Spatial: across entities, per frame.
        let mut xs = tokens.reshape([b * h, n, d]);
        let vs_ = valid.reshape([b * h, n]);
        for blk in &self.spatial {
            xs = blk.forward(&xs, &vs_);
        }
        // Temporal: across frames, per entity.
        let seq = |t: &Tensor| t.view([b, h, n, d]).permute([0, 2, 1, 3]).reshape([b * n, h, d]);
        let vt = valid.permute([0, 2, 1]).reshape([b * n, h]);
        let xt = self.temporal(seq(&tokens), &vt);
        let fused = self.fuse(&seq(&xs), &xt, &vt).view([b, n, d]);
        mask_rows(&fused, &valid.select(1, h - 1)).to_kind(Kind::Float)
    }

    /// Robots and pedestrians through every frame; POIs as static tokens.
    fn forward_static(&self, batch: &ObsBatch, x: &Scaled) -> Tensor {
        let (moving, moving_valid) = self.moving_tokens(batch, x);
        let size = moving.size();
        let (b, h, m, d) = (size[0], size[1], size[2], size[3]);
        let pois = self.poi_tokens_now(x);
        let p = pois.size()[1];
        let poi_valid = &batch.poi_mask;
        // Spatial: moving entities per frame against that frame's entities
        // and the POIs; POIs at the current frame only.
        let mut xm = moving.reshape([b * h, m, d]);
        let vm = moving_valid.reshape([b * h, m]);
        let mut xp = pois.shallow_clone();
        let keys_valid = Tensor::cat(&[vm.shallow_clone(), poi_valid.unsqueeze(1).expand([b, h, p], false).reshape([b * h, p])], 1);
        let keys_valid_now = Tensor::cat(&[moving_valid.select(1, h - 1), poi_valid.shallow_clone()], 1);
        for blk in &self.spatial {
            let km = blk.keys_values(&xm);
            let kp = blk.keys_values(&xp);
            let next_m = blk.forward_with(&xm, &vm, &km.cat(&kp.repeat_frames(h)), &keys_valid);
            xp = blk.forward_with(&xp, poi_valid, &km.frame(b, h, h - 1).cat(&kp), &keys_valid_now);
            xm = next_m;
        }
        // Temporal and cross-modal: moving entities over H frames, POIs over one.
        let seq = |t: &Tensor| t.view([b, h, m, d]).permute([0, 2, 1, 3]).reshape([b * m, h, d]);
        let vt = moving_valid.permute([0, 2, 1]).reshape([b * m, h]);
        let fused_m = self.fuse(&seq(&xm), &self.temporal(seq(&moving), &vt), &vt).view([b, m, d]);
        let vp = poi_valid.reshape([b * p, 1]);
        let xt_p = self.temporal(pois.reshape([b * p, 1, d]), &vp);
        let fused_p = self.fuse(&xp.reshape([b * p, 1, d]), &xt_p, &vp).view([b, p, d]);
        let valid_now = Tensor::cat(&[moving_valid.select(1, h - 1), poi_valid.shallow_clone()], 1);
        mask_rows(&Tensor::cat(&[fused_m, fused_p], 1), &valid_now).to_kind(Kind::Float)
    }
}
