"""Namespace-aware mapping between the files' channel names and the scene's plugs."""

import pytest

from audio2rig_hooks import names
from audio2rig_hooks.errors import MappingError

SCENE = [
    "|rig|shirley:jaw_ctrl.translateY",
    "shirley:FgBlendShape.mouth_funnel_dl",
    "shirley:brow_ctrl.raise",
    "bob:jaw_ctrl.translateY",
    "bob:FgBlendShape.mouth_funnel_dl",
    "shot:extra:jaw_ctrl.translateY",
    "head_ctrl.rotateY",
]


def test_split_and_strip():
    assert names.split_plug("|rig|ns:jaw_ctrl.translate.translateY") == (
        "|rig|ns:jaw_ctrl",
        "translate.translateY",
    )
    assert names.split_namespace("|rig|a:b:jaw_ctrl") == ("a:b", "jaw_ctrl")
    assert names.split_namespace("jaw_ctrl") == ("", "jaw_ctrl")
    assert names.channel_name("|rig|shirley:jaw_ctrl.translateY") == "jaw_ctrl.translateY"
    with pytest.raises(MappingError, match="not a node.attribute"):
        names.split_plug("jaw_ctrl")


def test_maps_into_the_chosen_namespace():
    m = names.map_channels(
        ["jaw_ctrl.translateY", "FgBlendShape.mouth_funnel_dl", "brow_ctrl.raise"],
        SCENE,
        namespace=":shirley:",
    )
    assert m.complete
    assert m.found == {
        "jaw_ctrl.translateY": "|rig|shirley:jaw_ctrl.translateY",
        "FgBlendShape.mouth_funnel_dl": "shirley:FgBlendShape.mouth_funnel_dl",
        "brow_ctrl.raise": "shirley:brow_ctrl.raise",
    }
    nested = names.map_channels(["jaw_ctrl.translateY"], SCENE, namespace="shot:extra")
    assert nested.found == {"jaw_ctrl.translateY": "shot:extra:jaw_ctrl.translateY"}
    root = names.map_channels(["head_ctrl.rotateY", "jaw_ctrl.translateY"], SCENE, namespace="")
    assert root.found == {"head_ctrl.rotateY": "head_ctrl.rotateY"}
    assert root.missing == ["jaw_ctrl.translateY"]


def test_missing_and_ambiguous_channels_are_listed_never_skipped():
    m = names.map_channels(
        ["jaw_ctrl.translateY", "head_ctrl.rotateY", "tongue_ctrl.up", "brow_ctrl.raise"], SCENE
    )
    assert m.found == {
        "head_ctrl.rotateY": "head_ctrl.rotateY",
        "brow_ctrl.raise": "shirley:brow_ctrl.raise",
    }
    assert m.missing == ["tongue_ctrl.up"]
    assert list(m.ambiguous) == ["jaw_ctrl.translateY"]
    assert not m.complete
    with pytest.raises(MappingError) as e:
        m.require_complete()
    text = str(e.value)
    assert "tongue_ctrl.up: no such controller" in text
    assert "jaw_ctrl.translateY: matches 3 controllers" in text and "choose a namespace" in text


def test_publish_names_refuse_two_characters_at_once():
    assert names.channels_for_plugs(["shirley:jaw_ctrl.ty", "shirley:brow.raise"]) == {
        "jaw_ctrl.ty": "shirley:jaw_ctrl.ty",
        "brow.raise": "shirley:brow.raise",
    }
    with pytest.raises(MappingError, match="both publish as jaw_ctrl.ty"):
        names.channels_for_plugs(["shirley:jaw_ctrl.ty", "bob:jaw_ctrl.ty"])


def test_select_nodes_by_pattern_and_namespace():
    nodes = ["shirley:jaw_ctrl", "shirley:brow_ctrl", "shirley:body_geo", "bob:jaw_ctrl", "cam"]
    assert names.select_nodes(nodes, ["*_ctrl"]) == [
        "shirley:jaw_ctrl",
        "shirley:brow_ctrl",
        "bob:jaw_ctrl",
    ]
    assert names.select_nodes(nodes, ["*_ctrl"], "shirley") == [
        "shirley:jaw_ctrl",
        "shirley:brow_ctrl",
    ]
    assert names.select_nodes(nodes, namespace="bob") == ["bob:jaw_ctrl"]
    assert names.select_nodes(nodes, ["jaw*", "brow*"], "shirley") == [
        "shirley:jaw_ctrl",
        "shirley:brow_ctrl",
    ]
