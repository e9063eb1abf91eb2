//! The bundled 8-bit goal encoder against values computed independently: the semantic class
//! table was built from the full-precision model (and checked against a NumPy BERT), so the
//! quantized copy must give the same class embeddings, and WordPiece must spell ordinary words.

use planner::semantic::{bundled_path, class_phrase, SemanticTable};
use planner::text_encoder::{bundled_dir, TextEncoder};

fn cosine(a: &[f32], b: &[f32]) -> f32 {
    let dot: f32 = a.iter().zip(b).map(|(x, y)| x * y).sum();
    let na: f32 = a.iter().map(|x| x * x).sum::<f32>().sqrt();
    let nb: f32 = b.iter().map(|x| x * x).sum::<f32>().sqrt();
    dot / (na * nb)
}

#[test]
fn the_quantized_encoder_reproduces_the_full_precision_class_table() {
    let encoder = TextEncoder::load(&bundled_dir()).unwrap();
    let table = SemanticTable::load(&bundled_path()).unwrap();
    let mut worst = 1.0f32;
    let mut checked = 0;
    for class in [
        "Apple",
        "ButterKnife",
        "SinkBasin",
        "Fridge",
        "DeskLamp",
        "CounterTop",
    ] {
        let i = table.index_of(class).unwrap();
        let c = cosine(&encoder.embed(&class_phrase(class)).unwrap(), table.row(i));
        worst = worst.min(c);
        checked += 1;
    }
    assert_eq!(checked, 6);
    assert!(worst > 0.99, "worst cosine {worst}");
    // Different classes stay apart: the quantized apple is not the fridge.
    let apple = encoder.embed("apple").unwrap();
    let fridge = table.row(table.index_of("Fridge").unwrap());
    assert!(cosine(&apple, fridge) < 0.9);
}

#[test]
fn goal_tokens_are_one_contextual_state_per_wordpiece() {
    let encoder = TextEncoder::load(&bundled_dir()).unwrap();
    assert_eq!(encoder.dim(), 384);
    // [CLS] put a mug in the fridge [SEP]: 8 tokens.
    let states = encoder.token_states("Put a mug in the fridge").unwrap();
    assert_eq!(states.len(), 8 * 384);
    // Context changes a word's state: "mug" after "put a" and after "wash the".
    let other = encoder.token_states("Wash the mug in the fridge").unwrap();
    let mug = |s: &[f32]| s[3 * 384..4 * 384].to_vec();
    let c = cosine(&mug(&states), &mug(&other));
    assert!(c < 0.999 && c > 0.5, "cosine {c}");
    // Everyday words, rare words and typos are spelt in word pieces, never [UNK].
    for text in [
        "Stow the plunger in the cupboard",
        "put two books on the tabel",
        "toliet",
    ] {
        assert_eq!(encoder.unknown_words(text).unwrap(), 0, "{text}");
    }
}
