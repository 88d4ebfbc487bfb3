//! Each branch's global feature (what the domain classifier sees) and its domain logit, for
//! the real and the synthetic samples of one shard folder, written as JSON.
//!
//! On evaluation shards rendered at the test poses (`synth render --around test --trans 0
//! --rot 0`), the two domains show the same poses, so a classifier that separates them reads
//! the domain and nothing else. A linear probe fitted on these features (outside: numpy) says
//! whether the features still carry the domain; the trained classifier's logits say whether the
//! adversarial game left it at chance. BENCHMARKS.md, trainer, "Session 26".
//!
//! `cargo build --workspace --example domain_features`, then
//! `target/debug/examples/domain_features CHECKPOINT_DIR SHARDS_DIR OUT.json`.
use synth::shard::Domain;
use trainer::backend::host_f32;
use trainer::{data, eval, train};

/// Samples per forward pass.
const BATCH: usize = 16;

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    anyhow::ensure!(args.len() == 4, "usage: domain_features CHECKPOINT_DIR SHARDS_DIR OUT.json");
    let dir = eval::resolve_checkpoint(std::path::Path::new(&args[1]))?;
    let meta = train::read_meta(&dir)?;
    let device = trainer::backend::BackendKind::Flex.device().map_err(anyhow::Error::msg)?;
    let (net, _) = eval::load_eval_model(&dir, &meta, eval::WeightsArg::Ema, &device)?;
    let mut out = serde_json::Map::new();
    for domain in [Domain::Real, Domain::Synthetic] {
        let items = eval::shard_items(std::path::Path::new(&args[2]), domain, &meta.net, &meta.norm)?;
        // [branch] -> ([sample] -> feature, [sample] -> logit)
        let mut per_branch: Vec<(Vec<Vec<f32>>, Vec<f32>)> = vec![(vec![], vec![]); net.branches.len()];
        for chunk in items.chunks(BATCH) {
            let refs: Vec<&data::Item> = chunk.iter().collect();
            let (images_b3hw, _) = data::batch(&refs, &meta.norm, &device);
            for ((global_bc, logit_b1), (features, logits)) in net.domain_features(images_b3hw).into_iter().zip(per_branch.iter_mut()) {
                let c = global_bc.dims()[1];
                logits.extend(host_f32(logit_b1));
                features.extend(host_f32(global_bc).chunks(c).map(<[f32]>::to_vec));
            }
        }
        let branches: Vec<serde_json::Value> = per_branch.into_iter().map(|(f, l)| serde_json::json!({"features": f, "logits": l})).collect();
        out.insert(domain.to_string(), serde_json::Value::Array(branches));
    }
    std::fs::write(&args[3], serde_json::to_string(&out)?)?;
    Ok(())
}
