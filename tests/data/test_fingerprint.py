import hashlib
import json

from conftest import tiny_dataset

from kaoffline.data.reader import dataset_fingerprint, frames_fingerprint


def test_frames_fingerprint_is_the_frames_alone(tmp_path):
    """Two folders with the same episodes have one frames fingerprint though their metadata differ
    (a rebuild on another machine names other paths); one changed value changes it."""
    tiny_dataset(tmp_path / "a")
    tiny_dataset(tmp_path / "b")
    meta = tmp_path / "b" / "meta" / "kaoffline.json"
    meta.write_text(json.dumps({**json.loads(meta.read_text()), "behaviour_policy": {"spec": "/elsewhere/p"}}))

    def bump(episode, features):
        episode["action"][3, 0] += 0.5

    tiny_dataset(tmp_path / "c", mutate=bump)
    a, b, c = (frames_fingerprint(tmp_path / n) for n in "abc")
    assert a == b and a != c
    assert dataset_fingerprint(tmp_path / "a") != dataset_fingerprint(tmp_path / "b")
    # by hand: sha256 over each data parquet file's relative name, then its bytes
    h = hashlib.sha256()
    for f in sorted((tmp_path / "a" / "data").rglob("*.parquet")):
        h.update(f.relative_to(tmp_path / "a").as_posix().encode() + f.read_bytes())
    assert a == h.hexdigest()
