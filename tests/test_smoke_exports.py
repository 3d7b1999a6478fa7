"""Each file the smoke runs export keeps its recorded bytes: the detectors', the sorter's, the MLP core's.

As tests/test_export.py pins the MLP writers' files, this pins each file of `<run>/export` of
the shared smoke runs (conftest.SMOKE_RUNS, made with `toolchain run RECIPE`): sha256, first 16
hex digits, of the bytes with what depends on where and with which version they were made
replaced: the toolchain version by VERSION, the recipe's path (recipe.yaml says what it was
resolved from) by RECIPE, and, where one file lists another's sha256 (manifest.json,
.written-by-toolchain.json), that sha256 by `sha256:NAME` (the file itself is pinned apart).
Recorded at 4c85011, before issue 23's refactoring (the same bytes as its baseline runs): what a
user gets must not change with it. Issue 24 added the recipe sections `qat` and
`quantize.search`: the files that hold the resolved recipe or its keys (recipe.yaml,
manifest.json, stage.json) were pinned again then, every other file kept its bytes. Issue 25
added the detector's HLS source, test bench and layer vectors (new files, and the C header's
new #defines and array guard, the manifest's `accelerator` statement, the export's metrics):
those were pinned then; every weight, ROM and vector file kept its bytes, and the MLP's and the
sorter's exports changed only in their C header's array guard.
"""

import hashlib
from pathlib import Path

import pytest

from conftest import smoke_recipe
from toolchain import __version__

# The chain-code export's stage.json records the train stage's fingerprint, which covers the bytes
# of train/model.pt, and model.pt holds the training run's digest, which names the dataset's
# files by their paths: that one file differs between run folders (two runs into the same folder
# give the same bytes; its keys and the export's other files do not differ at all).
UNPINNED = {"chaincode": {"stage.json"}}


def exported_digests(export: Path, recipe: Path) -> dict[str, str]:
    files = {p.name: p.read_bytes() for p in sorted(export.iterdir()) if p.is_file()}
    listed = {hashlib.sha256(data).hexdigest().encode(): f"sha256:{name}".encode() for name, data in files.items()}

    def normalized(data: bytes) -> bytes:
        for sha, name in listed.items():
            data = data.replace(sha, name)
        return data.replace(__version__.encode(), b"VERSION").replace(str(recipe).encode(), b"RECIPE")

    return {name: hashlib.sha256(normalized(data)).hexdigest()[:16] for name, data in files.items()}


PINNED = {
    "chaincode": {
        ".written-by-toolchain.json": "825bd790ff21ec4b", "bias1.coe": "57d3ba7d38a84df6", "bias1.mem":
        "e7e8874a67891442", "bias1.mif": "50f15bdbff1b59e1", "bias2.coe": "1a0fdfc55297f5ac", "bias2.mem":
        "8cf1cc3cfe2d65d7", "bias2.mif": "73d6d726c936ca46", "chaincode_mlp_smoke_core.h": "88dbce4f16ae284a",
        "chaincode_mlp_smoke_core.v": "a5b79d883f41155c", "chaincode_mlp_smoke_core_pkg.vhd":
        "e0badddeffb05bd6", "chaincode_mlp_smoke_tb.v": "0834ddbde0b0b3b6", "manifest.json": "0c8b973aab7ba823",
        "metrics.json": "8d0fa42496c107b6", "mlp.onnx": "3867857d03ed568b", "recipe.yaml": "a3c284f4c39a54c9",
        "rom1.coe": "86a003f76d5dedd8", "rom1.mem": "90824c2eb078fc3b", "rom1.mif": "b11f3780e22b8c7a",
        "rom2.coe": "75db9b5e7f24a66e", "rom2.mem": "d019c9145ff2d7a7", "rom2.mif": "6f8786d741d34f41",
        "rom3.coe": "093749377a4d0d3f", "rom3.mem": "48d5be0312b430ad", "rom3.mif": "ee5a59b9e54ce137",
        "vectors_in.mem": "f9ca34e9042e70bf", "vectors_out.mem": "0fd21f44dff90099",
    },
    "fruit": {
        ".written-by-toolchain.json": "cb9a55a237fd050e", "class_rank.coe": "63bcdb943f4da1f2",
        "class_rank.mem": "3a226ce6d3620544", "class_rank.mif": "23d4af1f59827739",
        "fruit_sorter_smoke_classifier.h": "c6cf2215acc65ba4", "fruit_sorter_smoke_classifier_pkg.vhd":
        "d682736235b94f61", "manifest.json": "cac343d928a3e451", "metrics.json": "d15bbfbc335fbd16",
        "recipe.yaml": "b26635f006f97e25", "stage.json": "6a4502f6c4d0d171", "threshold_high.coe":
        "60b44a9dce395022", "threshold_high.mem": "8cc03c4a482eed61", "threshold_high.mif": "fe406685c3d3c3b9",
        "threshold_low.coe": "6e2040630525397e", "threshold_low.mem": "5b7ee9a179b5f03f", "threshold_low.mif":
        "afd936d42abded16", "threshold_weight.coe": "6451922a6ad51797", "threshold_weight.mem":
        "864d48a17dd15e25", "threshold_weight.mif": "b16434cc7d4d4606", "vectors_in.mem": "28a8f70db0fc075e",
        "vectors_out.mem": "4b265b5652fe4b89",
    },
    "tydet": {
        ".written-by-toolchain.json": "f0106cda225f3a94", "CMakeLists.txt": "a68992a23e5729f3", "Makefile":
        "4aa1f621aca8c238", "hls_accelerator.cpp": "31c0fd80e707e78b", "hls_accelerator.h": "24f0e350f73662b2",
        "hls_layer_vectors.mem": "84cc6f76688bbc78", "hls_layers.h": "82ecd45326d4577f", "hls_testbench.cpp":
        "ea6235aec3688bf8", "layer0.bias.coe": "4b3bdce09ff62bd7", "layer0.bias.mem": "6fbb41199b20618b",
        "layer0.bias.mif": "91cf57c7c052928c", "layer0.weight.coe": "14c798b05330885d", "layer0.weight.mem":
        "c1068628ee3c103d", "layer0.weight.mif": "a6ad5557a19e429f", "layer10.bias.coe": "f94ebfdab01df294",
        "layer10.bias.mem": "ca27c1b50472aaf4", "layer10.bias.mif": "46ef4721783ba50d", "layer10.weight.coe":
        "7da50edc67a9b2ca", "layer10.weight.mem": "ebf64e014e087f99", "layer10.weight.mif": "c137afa10e99a35b",
        "layer12.bias.coe": "ce11b93ecc7fddb8", "layer12.bias.mem": "9262fe57cc3a5445", "layer12.bias.mif":
        "e8001cbb5a3a8ccc", "layer13.bias.coe": "0d24cd1c28112a95", "layer13.bias.mem": "794e8e9a61e34df8",
        "layer13.bias.mif": "9fdb9432105956ff", "layer13.weight.coe": "e848eb4bc3d41c52", "layer13.weight.mem":
        "f5ee35390c5e6361", "layer13.weight.mif": "da0ff25b420fcd60", "layer14.bias.coe": "a612fb69f702d02f",
        "layer14.bias.mem": "61d5fd540c90b224", "layer14.bias.mif": "14a7dc1aa26728c5", "layer14.weight.coe":
        "1ec65a143f1d1202", "layer14.weight.mem": "e2c3d58e79a35c1c", "layer14.weight.mif": "25d11a1ea06dfbd7",
        "layer15.bias.coe": "b2a1b120fe038e6c", "layer15.bias.mem": "ab82e0d69697f987", "layer15.bias.mif":
        "25d517572f654914", "layer15.weight.coe": "efebae4407ae2931", "layer15.weight.mem": "4f52aa71c73c7874",
        "layer15.weight.mif": "7d4aa89d64c60491", "layer2.bias.coe": "ce4e054912a41b59", "layer2.bias.mem":
        "9d2b48bf3f8cb803", "layer2.bias.mif": "c65e4c775981b692", "layer2.weight.coe": "99dd599a92b21349",
        "layer2.weight.mem": "ef45d6ef8a14a5c9", "layer2.weight.mif": "ac9b2b3956803872", "layer4.bias.coe":
        "8b32af1b9d572c1c", "layer4.bias.mem": "6e1fa8925f9fa52d", "layer4.bias.mif": "33d7e39f2a826d98",
        "layer4.weight.coe": "296058246bb96ae1", "layer4.weight.mem": "0c13a759488a3667", "layer4.weight.mif":
        "6608618d3e705b80", "layer6.bias.coe": "3fd1bc751b46a2b1", "layer6.bias.mem": "76825523d94b0de1",
        "layer6.bias.mif": "36417da81af51509", "layer6.weight.coe": "e1391247379592ec", "layer6.weight.mem":
        "7061059902b396b1", "layer6.weight.mif": "862967eb78c58d81", "layer8.bias.coe": "c86aab6b12a052ae",
        "layer8.bias.mem": "39fbe5338624251f", "layer8.bias.mif": "984cee4ce708d083", "layer8.weight.coe":
        "fc559677116a116d", "layer8.weight.mem": "aeb220847a3ae55a", "layer8.weight.mif": "5558226500e447b0",
        "manifest.json": "5b09ab9456abd33e", "metrics.json": "3650ad54d2219679", "model.cfg":
        "f14c900450cc734d", "recipe.yaml": "a5ae0e2064943623", "stage.json": "9c22c4a7192dda5c",
        "tydet_smoke_accelerator.h": "5c18588eb2ed38e6", "vectors_in.mem": "f83204fe06fd27c1",
        "vectors_layer15.mem": "dd8253f248eb4d5f", "weights.bin": "cbfa1180cafc2b88",
    },
    "yolov3-tiny": {
        ".written-by-toolchain.json": "5b7e87f3d99a02a0", "CMakeLists.txt": "5e76031eb18701bb", "Makefile":
        "49cd3464e8140015", "hls_accelerator.cpp": "31c0fd80e707e78b", "hls_accelerator.h": "24f0e350f73662b2",
        "hls_layer_vectors.mem": "7914713963ae430f", "hls_layers.h": "7d3f5da2a3ca79ea", "hls_testbench.cpp":
        "ea6235aec3688bf8", "layer0.bias.coe": "ed8cc9c8a6bb8a07", "layer0.bias.mem": "8fd7d69b74fe56c5",
        "layer0.bias.mif": "0bbccc4bb33c4e5d", "layer0.weight.coe": "ba24e0429122af33", "layer0.weight.mem":
        "55afa2fd4c1146d6", "layer0.weight.mif": "77e436169c370556", "layer10.bias.coe": "ec0bb00df773c04e",
        "layer10.bias.mem": "6f403eb0db2333e2", "layer10.bias.mif": "63a3c403a4277225", "layer10.weight.coe":
        "a1a1fb573b51c191", "layer10.weight.mem": "febb38bacb47a3bd", "layer10.weight.mif": "eb363287609b28f2",
        "layer12.bias.coe": "b12124de58257fc1", "layer12.bias.mem": "afbe262b05de0c38", "layer12.bias.mif":
        "317eabd5c9a7d09d", "layer12.weight.coe": "bcee874e2cfcb1db", "layer12.weight.mem": "62fd3d25089421de",
        "layer12.weight.mif": "551cb1703f400097", "layer13.bias.coe": "08a1d603b1a64147", "layer13.bias.mem":
        "f6306c2ea4457ae2", "layer13.bias.mif": "9c54efbf4be0cef8", "layer13.weight.coe": "d9e205485acf86a9",
        "layer13.weight.mem": "0354c89d7e1af592", "layer13.weight.mif": "d9d5407501b6f9a0", "layer14.bias.coe":
        "178aaed2b23df7f7", "layer14.bias.mem": "1fb00ccd838df874", "layer14.bias.mif": "7a2ad2cc27fd3794",
        "layer14.weight.coe": "8e66e2a5bb2500fa", "layer14.weight.mem": "3b08e3df9edc5265",
        "layer14.weight.mif": "2e647b4905b7ea4e", "layer15.bias.coe": "fec77d0940377826", "layer15.bias.mem":
        "6943555ec609732c", "layer15.bias.mif": "eee0f78dc5557363", "layer15.weight.coe": "73aa2cfa1c2e3595",
        "layer15.weight.mem": "4f1d765c5a4bf39d", "layer15.weight.mif": "cb92fab232f8c499", "layer18.bias.coe":
        "f97ef625e5459e4b", "layer18.bias.mem": "3170f79b55664daf", "layer18.bias.mif": "ead423d41dc5da01",
        "layer18.weight.coe": "d5f76071d1a8a740", "layer18.weight.mem": "bfbf9d8eb50bc5cb",
        "layer18.weight.mif": "9566af9d30bfcfdc", "layer2.bias.coe": "00cd54ed67ef10c9", "layer2.bias.mem":
        "c43cac1aace81747", "layer2.bias.mif": "90d9a52c1e759ebb", "layer2.weight.coe": "fa19dc7bfe35b669",
        "layer2.weight.mem": "2ec5a02ae252d151", "layer2.weight.mif": "60753bac64ce0b2e", "layer21.bias.coe":
        "23fb97821394f705", "layer21.bias.mem": "6ecae73729641ce8", "layer21.bias.mif": "25bea211b0d76946",
        "layer21.weight.coe": "c22c874fd927afd9", "layer21.weight.mem": "0b72154ea40a681d",
        "layer21.weight.mif": "8f8dcc2fb4fe920f", "layer22.bias.coe": "9c1cb121a9294348", "layer22.bias.mem":
        "ac186c8bfe9a9973", "layer22.bias.mif": "ffc8cbb229e65a90", "layer22.weight.coe": "da23f6d5f7b6b4cd",
        "layer22.weight.mem": "83af3d7644717a50", "layer22.weight.mif": "77676061b2af17bf", "layer4.bias.coe":
        "e973903f40e6d96e", "layer4.bias.mem": "e653792dd9020a4e", "layer4.bias.mif": "d25dd1b08648c13d",
        "layer4.weight.coe": "a741c7c137039e3f", "layer4.weight.mem": "e505940f01ecc013", "layer4.weight.mif":
        "76ddeed905d2f0ab", "layer6.bias.coe": "c6d33b96fc9a8d88", "layer6.bias.mem": "f688dc51e0395642",
        "layer6.bias.mif": "10bddc430381ba7f", "layer6.weight.coe": "cbf61fded503952c", "layer6.weight.mem":
        "bb124d86006b8768", "layer6.weight.mif": "12f125cf0db720b9", "layer8.bias.coe": "ab4bcd55e37c621c",
        "layer8.bias.mem": "e93c5b8b5fc65ca7", "layer8.bias.mif": "2f13b9c95126cde1", "layer8.weight.coe":
        "c5390eed2ae91d5a", "layer8.weight.mem": "43b53db0a6d98b2e", "layer8.weight.mif": "c9847eac12f2d0b7",
        "manifest.json": "88fb6ebde284cfc3", "metrics.json": "c87486161460d751", "model.cfg":
        "c12e98241baca460", "recipe.yaml": "3bd2827a180b944b", "stage.json": "9892f34b381eb515",
        "vectors_in.mem": "f83204fe06fd27c1", "vectors_layer15.mem": "190e87fa666862f8", "vectors_layer22.mem":
        "9e02b0df657352cc", "weights.bin": "9f8eda010789ded4", "yolov3_tiny_smoke_accelerator.h":
        "386c8d0528642596",
    },
}


@pytest.mark.parametrize("name", sorted(PINNED))
def test_smoke_export_files_keep_their_recorded_bytes(smoke_runs, name):
    found = exported_digests(smoke_runs(name) / "export", smoke_recipe(name))
    for unpinned in UNPINNED.get(name, ()):
        found.pop(unpinned)
    assert found == PINNED[name]
