//! The network's parts: gradient reversal, the Swin-V2 window geometry, forward shapes of every
//! variant, and timm weights arriving in the right tensors from a hand-built safetensors file.
use std::io::Write;

use burn::module::Module;
use burn::tensor::{Device, Distribution, Tensor};
use trainer::model::grloc::grad_reverse;
use trainer::model::swin_v2::{drop_path, relative_tables, SwinV2Config, WindowGeometry};
use trainer::model::{weights, NetConfig, Variant};

fn host(t: Tensor<2>) -> Vec<f32> {
    t.into_data().convert::<f32>().try_to_vec::<f32>().unwrap()
}

#[test]
fn gradient_reversal_is_identity_forward_and_negates_the_gradient() {
    let device = Device::flex().autodiff();
    let x = Tensor::<2>::random([3, 4], Distribution::Uniform(-1.0, 1.0), &device).require_grad();
    let w = Tensor::<2>::random([3, 4], Distribution::Uniform(-1.0, 1.0), &device);
    let lambda = 0.7;
    let y = grad_reverse(x.clone(), lambda);
    assert_eq!(host(y.clone()), host(x.clone()), "forward must be the identity");
    let grads = (y * w.clone()).sum().backward();
    let g = host(x.grad(&grads).unwrap());
    let expected: Vec<f32> = host(w.without_autodiff()).iter().map(|v| -lambda * v).collect();
    for (a, b) in g.iter().zip(&expected) {
        assert!((a - b).abs() < 1e-6, "{a} vs {b}");
    }
}

/// Stochastic depth: whole samples dropped or scaled by 1 / (1 - rate) on an autodiff device
/// (the gradient follows the same mask), the identity without one; timm's linear rule per block.
#[test]
fn drop_path_drops_whole_samples_in_training_only() {
    let rate = 0.5;
    let x = Tensor::<3>::ones([400, 3, 2], &Device::flex());
    assert_eq!(drop_path(x.clone(), rate).into_data(), x.into_data(), "inference must be the identity");
    let device = Device::flex().autodiff();
    let x = Tensor::<3>::ones([400, 3, 2], &device).require_grad();
    let y = drop_path(x.clone(), rate);
    let values = y.clone().into_data().convert::<f32>().try_to_vec::<f32>().unwrap();
    let grad = x.grad(&y.sum().backward()).unwrap().into_data().convert::<f32>().try_to_vec::<f32>().unwrap();
    let mut kept = 0;
    for (sample, g) in values.chunks(6).zip(grad.chunks(6)) {
        let expect = if sample[0] == 0.0 { 0.0 } else { 2.0 };
        kept += usize::from(expect > 0.0);
        assert!(sample.iter().chain(g).all(|v| *v == expect), "a sample is dropped or kept whole: {sample:?}, grad {g:?}");
    }
    // Binomial(400, 0.5): 200 +- 10; 140..260 is six standard deviations.
    assert!((140..=260).contains(&kept), "{kept} of 400 kept at rate 0.5");
    let cfg = SwinV2Config { drop_path: 0.2, ..SwinV2Config::nano() };
    for (i, want) in [0.0, 0.05, 0.1, 0.15, 0.2].into_iter().enumerate() {
        assert!((cfg.block_drop_path(i) - want).abs() < 1e-12, "block {i}: {} vs {want}", cfg.block_drop_path(i));
    }
}

/// The neck's matmul resize against burn's own bilinear interpolation (flex has both) and a
/// hand-computed case; its gradient exists where interpolation's backward does not (wgpu).
#[test]
fn matmul_resize_equals_bilinear_interpolation() {
    use burn::tensor::module::interpolate;
    use burn::tensor::ops::{InterpolateMode, InterpolateOptions};
    use trainer::model::grloc::{interpolation_matrix, resize_bilinear};
    // 3 -> 5, align_corners: samples at 0, 0.5, 1, 1.5, 2.
    let m = interpolation_matrix(3, 5);
    let expect = [1.0, 0.0, 0.0, 0.5, 0.5, 0.0, 0.0, 1.0, 0.0, 0.0, 0.5, 0.5, 0.0, 0.0, 1.0];
    assert_eq!(m, expect);
    let device = Device::flex();
    for (h, w, n) in [(5, 7, 4), (3, 4, 16), (12, 16, 16), (1, 6, 3)] {
        let x = Tensor::<4>::random([2, 3, h, w], Distribution::Normal(0.0, 1.0), &device);
        let ours = resize_bilinear(x.clone(), n);
        let burn = interpolate(x, InterpolateOptions::new(InterpolateMode::Bilinear).with_output_size([n, n]));
        assert_eq!(ours.dims(), [2, 3, n, n]);
        let diff = (ours - burn).abs().max().into_scalar::<f32>();
        assert!(diff < 1e-5, "{h}x{w} -> {n}: max difference {diff}");
    }
    let ad = Device::flex().autodiff();
    let x = Tensor::<4>::random([1, 2, 6, 8], Distribution::Normal(0.0, 1.0), &ad).require_grad();
    let grads = resize_bilinear(x.clone(), 16).sum().backward();
    // Each output row/column mixes inputs with weights summing to 1, so d(sum)/dx sums to n*n
    // per channel.
    let g = x.grad(&grads).expect("a gradient").sum().into_scalar::<f32>();
    assert!((g - 2.0 * 256.0).abs() < 1e-3, "{g}");
}

#[test]
fn window_masks_separate_shift_regions_and_padding() {
    // 6x6 tokens, window 4 -> padded to 8x8, shift 2.
    let g = WindowGeometry::new(6, 6, 4);
    assert_eq!((g.window, g.shift, g.hp, g.wp), (4, 2, 8, 8));
    let plain = g.mask_host(0);
    let n = 16;
    // Window 0 (rows 0-3, cols 0-3) has no padding: nothing masked.
    assert!(plain[..n * n].iter().all(|v| *v == 0.0));
    // Window 3 (rows 4-7, cols 4-7): tokens with row or col >= 6 are padding keys.
    let w3 = &plain[3 * n * n..4 * n * n];
    for a in 0..n {
        for b in 0..n {
            let (r, c) = (4 + b / 4, 4 + b % 4);
            let masked = r >= 6 || c >= 6;
            assert_eq!(w3[a * n + b] != 0.0, masked, "key ({r},{c})");
        }
    }
    // Shifted: in the rolled frame, row i comes from (i + 2) % 8; rows 6,7 come from 0,1 (wrapped).
    let shifted = g.mask_host(2);
    let w0 = &shifted[..n * n];
    // In window 0 of the rolled frame nothing wraps (rows 0-3 from 2-5) and nothing is padding.
    assert!(w0.iter().all(|v| *v == 0.0));
    // Bottom-right window: rows/cols 4,5 -> from 6,7 (padding), rows/cols 6,7 -> from 0,1.
    let w3 = &shifted[3 * n * n..4 * n * n];
    let token = |k: usize| (4 + k / 4, 4 + k % 4);
    let region = |i: usize| if i < 4 { 0 } else if i < 6 { 1 } else { 2 };
    for a in 0..n {
        for b in 0..n {
            let ((ra, ca), (rb, cb)) = (token(a), token(b));
            let pad_b = (rb + 2) % 8 >= 6 || (cb + 2) % 8 >= 6;
            let same = region(ra) == region(rb) && region(ca) == region(cb);
            assert_eq!(w3[a * n + b] != 0.0, pad_b || !same, "query {a} key {b}");
        }
    }
}

#[test]
fn relative_position_tables_match_timm_at_the_corners() {
    let (table, index) = relative_tables(4);
    assert_eq!(table.len(), 7 * 7 * 2);
    // Offset (-3, -3) -> -8 after scaling -> -log2(9)/log2(8).
    let corner = -(9f64.log2() / 8f64.log2()) as f32;
    assert!((table[0] - corner).abs() < 1e-6 && (table[1] - corner).abs() < 1e-6);
    // Centre offset (0, 0) at index 3*7+3.
    assert_eq!((table[2 * 24], table[2 * 24 + 1]), (0.0, 0.0));
    // Token 0 with itself -> centre entry; token 0 with token 15 (3,3) -> offset (-3,-3) -> 0.
    assert_eq!(index[0], 24);
    assert_eq!(index[15], 0);
}

#[test]
fn every_variant_predicts_what_it_needs_at_the_right_shapes() {
    let device = Device::flex();
    for variant in Variant::all() {
        for backbone in ["nano", "vit-nano"] {
            let net = NetConfig::new(variant, backbone, 4, 64, 64).unwrap().init(&device);
            let image = Tensor::<4>::random([2, 3, 64, 64], Distribution::Normal(0.0, 1.0), &device);
            let pred = net.forward(image, 0.1);
            let expect_rays = matches!(variant, Variant::Grloc | Variant::GrOnly | Variant::NoPoint | Variant::Shared);
            let expect_points = matches!(variant, Variant::Grloc | Variant::GrOnly | Variant::NoRay | Variant::Shared);
            assert_eq!(pred.rays.is_some(), expect_rays, "{variant:?} {backbone}");
            assert_eq!(pred.points.is_some(), expect_points, "{variant:?} {backbone}");
            if let Some(r) = &pred.rays {
                assert_eq!(r.dims(), [2, 16, 3]);
                let norms = r.clone().powf_scalar(2.0).sum_dim(2).into_data().convert::<f32>().try_to_vec::<f32>().unwrap();
                assert!(norms.iter().all(|n| (n - 1.0).abs() < 1e-4), "rays are unit");
            }
            let branches = if matches!(variant, Variant::Grloc | Variant::GrOnly) { 2 } else { 1 };
            assert_eq!(pred.domain_logits.len(), branches);
            let d_cam = Tensor::<3>::random([2, 16, 3], Distribution::Uniform(-1.0, 1.0), &device);
            let (r, t) = trainer::model::GrlocNet::pose(&pred, d_cam.clone(), d_cam);
            assert_eq!((r.dims(), t.dims()), ([2, 3, 3], [2, 3]));
        }
    }
}

#[test]
fn image_sizes_the_backbone_cannot_take_are_refused_by_name() {
    let err = NetConfig::new(Variant::Grloc, "nano", 16, 250, 192).unwrap_err();
    assert!(err.contains("250x192") && err.contains("multiples of 32"), "{err}");
    assert!(NetConfig::new(Variant::Grloc, "huge", 16, 256, 192).unwrap_err().contains("unknown backbone"));
}

/// A Swin-V2 size as timm's `swin_transformer_v2.py` names it (patch 4, MLP ratio 4).
struct TimmSize {
    embed: usize,
    depths: [usize; 4],
    heads: [usize; 4],
    window: usize,
}

/// The `nano` size (this project's; not in timm).
const NANO: TimmSize = TimmSize { embed: 32, depths: [1, 1, 2, 1], heads: [1, 2, 4, 8], window: 8 };

/// timm's state-dict keys and shapes of a Swin-V2 backbone (no classifier head), written out
/// by hand from timm's `swin_transformer_v2.py`, not from our module.
fn timm_backbone_tensors(size: &TimmSize) -> Vec<(String, Vec<usize>)> {
    let e = size.embed;
    let mut t = vec![
        ("patch_embed.proj.weight".to_string(), vec![e, 3, 4, 4]),
        ("patch_embed.proj.bias".into(), vec![e]),
        ("patch_embed.norm.weight".into(), vec![e]),
        ("patch_embed.norm.bias".into(), vec![e]),
    ];
    for i in 0..4 {
        let (c, heads) = (e << i, size.heads[i]);
        if i > 0 {
            t.push((format!("layers.{i}.downsample.reduction.weight"), vec![c, 2 * c]));
            t.push((format!("layers.{i}.downsample.norm.weight"), vec![c]));
            t.push((format!("layers.{i}.downsample.norm.bias"), vec![c]));
        }
        for j in 0..size.depths[i] {
            let p = format!("layers.{i}.blocks.{j}");
            for (name, shape) in [
                ("attn.logit_scale", vec![heads, 1, 1]),
                ("attn.q_bias", vec![c]),
                ("attn.v_bias", vec![c]),
                ("attn.cpb_mlp.0.weight", vec![512, 2]),
                ("attn.cpb_mlp.0.bias", vec![512]),
                ("attn.cpb_mlp.2.weight", vec![heads, 512]),
                ("attn.qkv.weight", vec![3 * c, c]),
                ("attn.proj.weight", vec![c, c]),
                ("attn.proj.bias", vec![c]),
                ("norm1.weight", vec![c]),
                ("norm1.bias", vec![c]),
                ("mlp.fc1.weight", vec![4 * c, c]),
                ("mlp.fc1.bias", vec![4 * c]),
                ("mlp.fc2.weight", vec![c, 4 * c]),
                ("mlp.fc2.bias", vec![c]),
                ("norm2.weight", vec![c]),
                ("norm2.bias", vec![c]),
            ] {
                t.push((format!("{p}.{name}"), shape));
            }
        }
    }
    t.push(("norm.weight".into(), vec![e << 3]));
    t.push(("norm.bias".into(), vec![e << 3]));
    t
}

/// The `nano` file: its backbone and a classifier weight, which timm files hold and we skip.
fn timm_nano_tensors() -> Vec<(String, Vec<usize>)> {
    let mut t = timm_backbone_tensors(&NANO);
    t.push(("head.fc.weight".into(), vec![1000, 256]));
    t
}

/// `tiny`, `base` and `large` are timm's sizes: the hyper-parameters of timm's model
/// definitions, every tensor a timm file holds (names and shapes) and, with the classifier head
/// of the published weights, the parameter counts on timm's model cards.
#[test]
fn timm_sizes_ask_for_timms_tensors_and_have_timms_parameter_counts() {
    // timm model name, hyper-parameters, classes of the published head, model-card Params (M).
    let sizes = [
        ("swinv2_tiny_window8_256", SwinV2Config::tiny(), TimmSize { embed: 96, depths: [2, 2, 6, 2], heads: [3, 6, 12, 24], window: 8 }, 1000, 28.3),
        ("swinv2_base_window8_256", SwinV2Config::base(), TimmSize { embed: 128, depths: [2, 2, 18, 2], heads: [4, 8, 16, 32], window: 8 }, 1000, 87.9),
        ("swinv2_large_window12_192.ms_in22k", SwinV2Config::large(), TimmSize { embed: 192, depths: [2, 2, 18, 2], heads: [6, 12, 24, 48], window: 12 }, 21841, 228.8),
    ];
    let device = Device::flex();
    for (timm, config, size, classes, params_m) in sizes {
        assert_eq!((config.embed_dim, config.depths.as_slice(), config.num_heads.as_slice(), config.window_size), (size.embed, &size.depths[..], &size.heads[..], size.window), "{timm}");
        assert_eq!((config.patch_size, config.mlp_ratio), (4, 4), "{timm}");
        let swin = config.init(&device);
        let mut asked = weights::timm_tensors(&swin);
        let mut expected = timm_backbone_tensors(&size);
        asked.sort();
        expected.sort();
        assert_eq!(asked, expected, "{timm}: the tensors a load asks for");
        let head = (size.embed << 3) * classes + classes;
        let total = swin.num_params() + head;
        assert!((total as f64 / 1e6 - params_m).abs() < 0.05, "{timm}: {total} parameters with the head, timm says {params_m}M");
    }
}

/// Value of element `k` of tensor `name` in the hand-built file.
fn value(name: &str, k: usize) -> f32 {
    let h = name.bytes().fold(7u32, |a, b| a.wrapping_mul(31).wrapping_add(b as u32));
    ((h % 1000) as f32) * 1e-3 + (k % 97) as f32 * 1e-4
}

/// The safetensors layout written by hand: u64 LE header size, JSON header, raw LE data.
fn write_safetensors(path: &std::path::Path, tensors: &[(String, Vec<usize>)], skip: Option<&str>, bad_shape: Option<&str>) {
    let mut header = String::from("{");
    let mut data = Vec::new();
    let mut first = true;
    for (name, shape) in tensors {
        if Some(name.as_str()) == skip {
            continue;
        }
        let mut shape = shape.clone();
        if Some(name.as_str()) == bad_shape {
            shape[0] += 1;
        }
        let count: usize = shape.iter().product();
        let start = data.len();
        for k in 0..count {
            data.extend_from_slice(&value(name, k).to_le_bytes());
        }
        if !first {
            header.push(',');
        }
        first = false;
        header.push_str(&format!("\"{name}\":{{\"dtype\":\"F32\",\"shape\":{shape:?},\"data_offsets\":[{start},{}]}}", data.len()));
    }
    header.push('}');
    let mut f = std::fs::File::create(path).unwrap();
    f.write_all(&(header.len() as u64).to_le_bytes()).unwrap();
    f.write_all(header.as_bytes()).unwrap();
    f.write_all(&data).unwrap();
}

fn values1(t: Tensor<1>) -> Vec<f32> {
    t.into_data().convert::<f32>().try_to_vec::<f32>().unwrap()
}

#[test]
fn timm_safetensors_weights_arrive_in_the_right_tensors() {
    let dir = std::env::temp_dir().join(format!("trainer-weights-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let file = dir.join("swinv2_nano.safetensors");
    let tensors = timm_nano_tensors();
    write_safetensors(&file, &tensors, None, None);
    let device = Device::flex();
    let swin = SwinV2Config::nano().init(&device);
    let (swin, report) = weights::load_timm(swin, &file).unwrap();
    assert_eq!(report.loaded, tensors.len() - 1);
    assert_eq!(report.unused, vec!["head.fc.weight".to_string()]);

    // A Linear weight arrives transposed: burn [in, out][i][o] = timm [out, in][o][i].
    let qkv = swin.layers[2].blocks[1].attn.qkv.weight.val().into_data().convert::<f32>().try_to_vec::<f32>().unwrap();
    let (c_in, c_out) = (128, 384);
    for (i, o) in [(0, 0), (5, 17), (127, 383), (64, 200)] {
        let k_file = o * c_in + i;
        assert_eq!(qkv[i * c_out + o], value("layers.2.blocks.1.attn.qkv.weight", k_file), "qkv[{i}][{o}]");
    }
    // LayerNorm weight -> gamma, bias -> beta; cpb_mlp.0 -> fc_in; logit_scale keeps its layout.
    let gamma = values1(swin.layers[1].blocks[0].norm2.gamma.val());
    assert_eq!(gamma[3], value("layers.1.blocks.0.norm2.weight", 3));
    let beta = values1(swin.norm.beta.as_ref().unwrap().val());
    assert_eq!(beta[255], value("norm.bias", 255));
    let cpb = swin.layers[0].blocks[0].attn.cpb_mlp.fc_in.weight.val().into_data().convert::<f32>().try_to_vec::<f32>().unwrap();
    assert_eq!(cpb[512 + 7], value("layers.0.blocks.0.attn.cpb_mlp.0.weight", 7 * 2 + 1), "fc_in[1][7] = file[7][1]");
    let ls = swin.layers[3].blocks[0].attn.logit_scale.val().into_data().convert::<f32>().try_to_vec::<f32>().unwrap();
    assert_eq!(ls[5], value("layers.3.blocks.0.attn.logit_scale", 5));
    let conv = swin.patch_embed.proj.weight.val().into_data().convert::<f32>().try_to_vec::<f32>().unwrap();
    assert_eq!(conv[100], value("patch_embed.proj.weight", 100), "conv weights keep PyTorch's layout");

    // A missing tensor and a wrong shape are named.
    write_safetensors(&file, &tensors, Some("layers.1.blocks.0.attn.v_bias"), None);
    let err = weights::load_timm(SwinV2Config::nano().init(&device), &file).unwrap_err().to_string();
    assert!(err.contains("missing") && err.contains("layers.1.blocks.0.attn.v_bias"), "{err}");
    write_safetensors(&file, &tensors, None, Some("layers.0.blocks.0.mlp.fc1.weight"));
    let err = weights::load_timm(SwinV2Config::nano().init(&device), &file).unwrap_err().to_string();
    assert!(err.contains("layers.0.blocks.0.mlp.fc1.weight") && err.contains("shape"), "{err}");
    std::fs::write(&file, b"not a safetensors file").unwrap();
    let err = weights::load_timm(SwinV2Config::nano().init(&device), &file).unwrap_err().to_string();
    assert!(err.contains("swinv2_nano.safetensors"), "{err}");
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn gradients_stay_finite_when_windows_are_padded() {
    // 96x64 -> token grids 24x16, 12x8, 6x4, 3x2: the 12x8 stage pads its windows with zero
    // tokens, whose normalisation must not turn the gradient into NaN.
    let device = Device::flex().autodiff();
    let net = NetConfig::new(Variant::Grloc, "nano", 4, 96, 64).unwrap().init(&device);
    let image = Tensor::<4>::random([2, 3, 64, 96], Distribution::Normal(0.0, 1.0), &device);
    let pred = net.forward(image, 0.5);
    let loss = pred.rays.unwrap().sum() + pred.points.unwrap().sum() + pred.domain_logits[0].clone().sum();
    let grads = loss.backward();
    let w = &net.branches[0].backbone.swin.as_ref().unwrap().patch_embed.proj.weight;
    let g = w.val().grad(&grads).expect("gradient").into_data().convert::<f32>().try_to_vec::<f32>().unwrap();
    assert!(g.iter().all(|v| v.is_finite()), "non-finite gradient in the patch embedding");
    assert!(g.iter().any(|v| *v != 0.0));
}

/// burn draws parameter ids at random and a record stores them, so the same weights used to
/// save as other bytes; numbered by position (`model::param_ids`), the same weights give the same
/// file. (Two networks are made and the first's values copied into the second: the flex RNG is
/// shared with the tests running beside this one, so a seed alone would not make them equal.)
#[test]
fn one_networks_weights_save_to_the_same_bytes_from_two_networks() {
    use burn::module::{ModuleMapper, ModuleVisitor, Param};
    #[derive(Default)]
    struct Collect(Vec<(u64, Tensor<1>)>);
    impl ModuleVisitor for Collect {
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            let value = param.val();
            let n = value.shape().num_elements();
            self.0.push((param.id.val(), value.reshape([n])));
        }
    }
    struct Overwrite(std::vec::IntoIter<(u64, Tensor<1>)>);
    impl ModuleMapper for Overwrite {
        fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
            let (_, value) = self.0.next().expect("same structure");
            param.map(|old| value.reshape(old.shape()))
        }
    }
    let device = Device::flex();
    let config = NetConfig::new(Variant::Grloc, "nano", 4, 64, 64).unwrap();
    let first = config.init(&device);
    let mut values = Collect::default();
    first.visit(&mut values);
    let ids: Vec<u64> = values.0.iter().map(|(id, _)| *id).collect();
    assert_eq!(ids, (1..=ids.len() as u64).collect::<Vec<_>>(), "float parameters numbered 1.. in visiting order");
    let second = config.init(&device).map(&mut Overwrite(values.0.into_iter()));
    let dir = std::env::temp_dir().join(format!("grloc-param-ids-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let mut files = Vec::new();
    for (k, net) in [first, second].into_iter().enumerate() {
        let file = dir.join(format!("model-{k}.bpk"));
        net.into_record().save(&file).unwrap();
        files.push(std::fs::read(&file).unwrap());
    }
    std::fs::remove_dir_all(&dir).unwrap();
    assert!(files[0] == files[1], "the same weights saved from two networks differ ({} vs {} bytes)", files[0].len(), files[1].len());
}
