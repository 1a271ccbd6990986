//! Micro-benchmark of the single libtorch ops the encoder is made of, at a
//! PPO minibatch's size (800 samples x 42 tokens x d = 64), 2 threads:
//! `scripts/with-libtorch cargo run --release -p hsam-policy --example opbench`.
//! Shows whether the encoder is GEMM- or element-wise-bound (BENCHMARKS.md).

use std::time::Instant;
use tch::{Device, Kind, Tensor};
fn t(name: &str, n: usize, f: &dyn Fn() -> Tensor) {
    let _ = f();
    let s = Instant::now();
    for _ in 0..n {
        let _ = f();
    }
    println!("{name:40} {:8.3} ms", 1e3 * s.elapsed().as_secs_f64() / n as f64);
}
fn main() {
    tch::set_num_threads(2);
    let o = (Kind::Float, Device::Cpu);
    let rows = 33600;
    let x = Tensor::randn([rows, 64], o);
    let y = Tensor::randn([rows, 64], o);
    let w = Tensor::randn([64, 64], o);
    let w2 = Tensor::randn([128, 64], o);
    let w3 = Tensor::randn([64, 128], o);
    let h = Tensor::randn([rows, 128], o);
    let b = Tensor::zeros([64], o);
    let lnw = Tensor::ones([64], o);
    t("add", 50, &|| &x + &y);
    t("mul", 50, &|| &x * &y);
    t("layer_norm", 50, &|| x.layer_norm([64], Some(&lnw), Some(&b), 1e-5, false));
    t("linear 64x64", 50, &|| x.linear(&w, Some(&b)));
    t("linear 64->128", 50, &|| x.linear(&w2, None::<Tensor>));
    t("linear 128->64", 50, &|| h.linear(&w3, None::<Tensor>));
    t("relu 128", 50, &|| h.relu());
    let xb = x.to_kind(Kind::BFloat16);
    let wb = w.to_kind(Kind::BFloat16);
    t("linear 64x64 bf16", 50, &|| xb.linear(&wb, None::<Tensor>));
    t("cast to bf16", 50, &|| x.to_kind(Kind::BFloat16));
    // attention: 3200 seqs (800 samples x 4 frames), 4 heads, 8 queries, 18 keys, dh 16
    let q = Tensor::randn([3200, 4, 8, 16], o);
    let k = Tensor::randn([3200, 4, 18, 16], o);
    let v = Tensor::randn([3200, 4, 18, 16], o);
    let bias = Tensor::zeros([3200, 1, 1, 18], o);
    t("sdpa 3200x4x8x18 bias", 50, &|| {
        Tensor::scaled_dot_product_attention(&q, &k, &v, Some(bias.shallow_clone()), 0.0, false, None, false)
    });
    t("sdpa 3200x4x8x18 nobias", 50, &|| Tensor::scaled_dot_product_attention(&q, &k, &v, None::<Tensor>, 0.0, false, None, false));
    t("manual attn", 50, &|| (q.matmul(&k.transpose(-2, -1)) * 0.25 + &bias).softmax(-1, Kind::Float).matmul(&v));
    let q2 = Tensor::randn([800, 4, 42, 16], o);
    let k2 = Tensor::randn([800, 4, 42, 16], o);
    let bias2 = Tensor::zeros([800, 1, 42, 42], o);
    t("sdpa 800x4x42x42 bias", 50, &|| {
        Tensor::scaled_dot_product_attention(&q2, &k2, &k2, Some(bias2.shallow_clone()), 0.0, false, None, false)
    });
    t("manual 800x4x42x42", 50, &|| (q2.matmul(&k2.transpose(-2, -1)) * 0.25 + &bias2).softmax(-1, Kind::Float).matmul(&k2));
    let a = Tensor::randn([3200, 4, 8, 16], o);
    t("transpose+reshape", 50, &|| a.transpose(1, 2).reshape([3200, 8, 64]));
    t("cat 2x", 50, &|| Tensor::cat(&[&x, &y], 0));
    // backward of linear+LN
    let xg = x.copy().set_requires_grad(true);
    t("fwd+bwd linear+ln+add", 20, &|| {
        let z = (xg.linear(&w, Some(&b)) + &xg).layer_norm([64], Some(&lnw), Some(&b), 1e-5, false);
        z.sum(Kind::Float).backward();
        z
    });
    let big = Tensor::randn([1024, 1024], o);
    t("matmul 1024^2", 20, &|| big.matmul(&big));
}
