//! Our BERT against candle-transformers' on the bundled goal encoder: the same token states,
//! bit for bit (the same operations in the same order), so every goal token, class vector and
//! checkpoint trained on them stays as it was.

use candle_core::{DType, Device, Tensor};
use candle_nn::VarBuilder;
use candle_transformers::models::bert::{BertModel, Config};

use super::{bundled_dir, dequantize, TextEncoder, QUANTIZED};

#[test]
fn the_token_states_are_candle_transformers_bert_bit_for_bit() {
    let dir = bundled_dir();
    let ours = TextEncoder::load(&dir).unwrap();
    let dev = Device::Cpu;
    let config: Config =
        serde_json::from_str(&std::fs::read_to_string(dir.join("config.json")).unwrap()).unwrap();
    let tensors = dequantize(candle_core::safetensors::load(dir.join(QUANTIZED), &dev).unwrap());
    let vb = VarBuilder::from_tensors(tensors.unwrap(), DType::F32, &dev);
    let reference = BertModel::load(vb, &config).unwrap();
    for text in [
        "Put a washed apple in the fridge.",
        "turn on the lamp while holding the remote",
        "a",
    ] {
        let ids = ours.encode(text).unwrap();
        let input = Tensor::new(ids.as_slice(), &dev)
            .unwrap()
            .unsqueeze(0)
            .unwrap();
        let want: Vec<f32> = reference
            .forward(
                &input,
                &input.zeros_like().unwrap(),
                Some(&input.ones_like().unwrap()),
            )
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1()
            .unwrap();
        let got = ours.token_states(text).unwrap();
        assert_eq!(got.len(), ids.len() * 384, "{text}");
        assert!(got == want, "{text}: the token states differ");
    }
}
