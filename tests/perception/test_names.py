import pytest

from spacedex.perception.names import NameNotFound, resolve_name

NAMES = ["red soda can", "green soda can", "yellow banana", "cereal box", "small cereal box"]


@pytest.mark.parametrize(
    ("text", "name"),
    [
        ("grab the red soda can", "red soda can"),
        ("Get the Red Soda-Can!", "red soda can"),
        ("grab the red can", "red soda can"),
        ("pick up the banana", "yellow banana"),
        ("grasp the cereal boxes", "cereal box"),
        ("grab the small cereal box", "small cereal box"),
        ("grab the yelow banana", "yellow banana"),
    ],
)
def test_resolves(text, name):
    assert resolve_name(text, NAMES) == name


def test_unknown_and_ambiguous():
    with pytest.raises(NameNotFound, match="no object in the scene matches 'grab the unicorn'"):
        resolve_name("grab the unicorn", NAMES)
    with pytest.raises(NameNotFound, match="ambiguous.*red soda can.*green soda can"):
        resolve_name("grab the soda can", NAMES)
    assert resolve_name("the can", ["red soda can", "cereal box"]) == "red soda can"
