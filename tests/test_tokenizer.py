import json

import pytest
import torch

from vlaos_core.model.tokenizer import Tokenizer, normalize

P = 16
CORPUS = [
    "Pick up the red cube and place it in the bowl",
    "What action should the robot take to put the red cube in the bowl then close the drawer?",
    "TASK: put the red cube in the bowl. PLAN: 1. pick up the red cube and place it in the bowl. 2. Stop. "
    "VISIBLE OBJECTS: red cube [12, 30, 20, 38], bowl [40, 28, 56, 44] SUBTASK REASONING: the cube is not in "
    "the bowl yet. SUBTASK: pick up the red cube. MOVE REASONING: the gripper is above the cube. MOVE: move down. "
    "GRIPPER POSITION: [16, 34, 16, 35, 17, 36]",
    "VISUAL OBJECT BBOXES: red cube <loc_115><loc_130>, bowl <loc_122><loc_183> VISUAL EE FLOW: "
    "<loc_37><loc_53><loc_69> VISUAL AFFORDANCE: <loc_115><loc_116>",
    "the drawer's handle is  right   of the bowl; open it (gently)!",
]


@pytest.fixture(scope="module")
def tok():
    return Tokenizer.fit(CORPUS, loc_grid=P)


def test_round_trip_is_the_normalised_text(tok):
    for text in CORPUS:
        ids = tok.encode(text)
        assert ids[0] == tok.bos_id and ids[-1] == tok.eos_id
        assert tok.unk_id not in ids
        assert tok.decode(ids) == normalize(text)
    assert normalize("  Two\tSPACES\n here ") == "two spaces here"


def test_every_loc_token_is_one_id_fixed_by_the_grid(tok):
    other = Tokenizer.fit(["something else entirely"], loc_grid=P)
    for i in range(P * P):
        ids = tok.encode(f"<loc_{i}>", bos=False, eos=False)
        assert ids == [tok.loc_id(i)] == [other.loc_id(i)]
        assert tok.decode(ids) == f"<loc_{i}>"
    pair = tok.encode("bowl <loc_7><loc_200>", bos=False, eos=False)
    assert pair[-2:] == [tok.loc_id(7), tok.loc_id(200)]
    with pytest.raises(ValueError, match="outside the 16x16 grid"):
        tok.loc_id(P * P)


def test_unseen_text_never_crashes(tok):
    ids = tok.encode("Grab the zebra, then <loc_999> and 98765 !", bos=False, eos=False)
    text = tok.decode(ids)
    assert text.count("<unk>") == 3  # "grab", "zebra", and the loc token outside the 16x16 grid
    assert "98765 !" in text  # unseen numbers are spelled digit by digit, punctuation is always known
    # "cube" only ever follows a space in the corpus; at the start of a text it is still one known token.
    assert tok.encode("cube", bos=False, eos=False) != [tok.unk_id] and len(tok.encode("cube")) == 3
    with pytest.raises(ValueError, match="outside the vocabulary"):
        tok.decode([tok.vocab_size])


def test_encode_batch_right_pads_and_masks(tok):
    texts = ["pick up the red cube", "close the drawer", ""]
    ids, mask = tok.encode_batch(texts)
    lengths = [len(tok.encode(t)) for t in texts]
    assert ids.dtype == torch.long and mask.dtype == torch.bool
    assert ids.shape == mask.shape == (3, max(lengths))
    assert mask.sum(1).tolist() == lengths
    for row, n in zip(ids, lengths):
        assert row[:n].tolist() == tok.encode(texts[lengths.index(n)])
        assert (row[n:] == tok.pad_id).all()
    cut, cut_mask = tok.encode_batch(texts, max_len=4)
    assert cut.shape == (3, 4) and cut_mask[0].all() and cut[0].tolist() == tok.encode(texts[0])[:4]
    with pytest.raises(TypeError, match="list of strings"):
        tok.encode_batch("one string")


def test_save_load_round_trip_and_bad_files(tok, tmp_path):
    path = tmp_path / "sub" / "tok.json"
    tok.save(path)
    loaded = Tokenizer.load(path)
    assert loaded.id_to_piece == tok.id_to_piece and loaded.vocab_size == tok.vocab_size
    assert loaded.fingerprint() == tok.fingerprint()
    assert [p.name for p in path.parent.iterdir()] == ["tok.json"]  # no temp file left behind
    for text in CORPUS:
        assert loaded.encode(text) == tok.encode(text)

    (tmp_path / "other.json").write_text(json.dumps({"format": "something/9"}))
    with pytest.raises(ValueError, match="expected a tokenizer with format"):
        Tokenizer.load(tmp_path / "other.json")
    (tmp_path / "broken.json").write_text("{not json")
    with pytest.raises(ValueError, match="not a tokenizer JSON"):
        Tokenizer.load(tmp_path / "broken.json")
