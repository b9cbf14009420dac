"""A plan's bytes, read once, into a YAML node tree, within bounds (docs/test_plans.md, "Input
bounds").  Past a bound the loader stops with a one-line PlanError instead of running out of
time, stack or memory:

* the document: at most MAX_BYTES, UTF-8;
* nesting: at most MAX_DEPTH levels, counted with aliases expanded (yaml's composer recurses per
  level, and so do the plan's walkers: nested repeats, nested overrides);
* aliases: at most MAX_NODES nodes once expanded (an alias maze of a few kB would otherwise be
  walked 2**n times), and no alias inside its own anchor (the walk would never end);
* every scalar, key or value: at most MAX_SCALAR characters.
"""

from __future__ import annotations

import yaml

from hil.errors import PlanError

MAX_BYTES = 1 << 20  # 1 MiB
MAX_DEPTH = 64
MAX_NODES = 250_000  # a 1 MiB plan written out, at 4 bytes a value
MAX_SCALAR = 4096


def read_source(file: str) -> bytes:
    """The plan's bytes, read once (a pipe gives them once); at most MAX_BYTES."""
    try:
        with open(file, "rb") as f:
            source = f.read(MAX_BYTES + 1)
    except OSError as e:
        raise PlanError(file, 0, "(file)", "a readable UTF-8 YAML file", f"{type(e).__name__}: {e}") from None
    return check_size(source, file)


def check_size(source: bytes, file: str) -> bytes:
    """The plan's bytes if they are at most MAX_BYTES, else the PlanError."""
    if len(source) > MAX_BYTES:
        raise PlanError(file, 0, "(file)", "a plan of at most 1 MiB", f"more than {MAX_BYTES} bytes")
    return source


def compose(source: bytes, file: str) -> yaml.Node:
    """The node tree of the plan's bytes (the walker reads it; nothing is constructed here)."""
    try:
        text = source.decode("utf-8")
    except UnicodeDecodeError as e:
        raise PlanError(file, 0, "(file)", "a readable UTF-8 YAML file", f"{type(e).__name__}: {e}") from None
    try:
        loader = _BoundedLoader(text, file)  # yaml's reader checks the characters here
        try:
            root = loader.get_single_node()
        finally:
            loader.dispose()
    except yaml.MarkedYAMLError as e:
        mark = e.problem_mark or e.context_mark
        line = mark.line + 1 if mark is not None else 0
        raise PlanError(file, line, "(document)", "valid YAML", e.problem or str(e)) from None
    except yaml.reader.ReaderError as e:
        line = text.count("\n", 0, e.position) + 1
        raise PlanError(file, line, "(document)", "valid YAML", f"the character {chr(e.character)!r} ({e.reason})") from None
    except yaml.YAMLError as e:
        raise PlanError(file, 0, "(document)", "valid YAML", str(e)) from None
    if root is None:
        raise PlanError(file, 1, "(document)", "a plan mapping (at least 'duration' or a scenario)", "an empty file")
    return root


class _BoundedLoader(yaml.SafeLoader):
    """yaml's safe loader that measures each node as it composes it: its nesting depth and its
    size with aliases expanded (an alias adds the size of the node it names)."""

    def __init__(self, text: str, file: str) -> None:
        super().__init__(text)
        self.file = file
        self.depth = 0
        self.measured: dict[int, tuple[int, int]] = {}  # id(node) -> (expanded size, expanded depth)

    def error(self, mark: yaml.Mark, expected: str, found: str) -> PlanError:
        return PlanError(self.file, mark.line + 1, "(document)", expected, found)

    def compose_node(self, parent: yaml.Node | None, index: object) -> yaml.Node:
        if self.check_event(yaml.AliasEvent):
            event = self.peek_event()
            named = self.anchors.get(event.anchor)
            if named is not None and id(named) not in self.measured:  # its anchor is still open
                raise self.error(event.start_mark, "an alias to a finished anchor", f"*{event.anchor} inside &{event.anchor}")
            return super().compose_node(parent, index)
        self.depth += 1
        if self.depth > MAX_DEPTH:
            raise self.error(self.peek_event().start_mark, f"values nested at most {MAX_DEPTH} levels deep",
                             "deeper nesting")
        node = super().compose_node(parent, index)
        self.depth -= 1
        self.measure(node)
        return node

    def measure(self, node: yaml.Node) -> None:
        if isinstance(node, yaml.ScalarNode):
            if len(node.value) > MAX_SCALAR:
                raise self.error(node.start_mark, f"a value of at most {MAX_SCALAR} characters",
                                 f"{len(node.value)} characters")
            self.measured[id(node)] = (1, 1)
            return
        children = node.value if isinstance(node, yaml.SequenceNode) else [n for kv in node.value for n in kv]
        sizes = [self.measured[id(c)] for c in children]
        size = 1 + sum(s for s, _ in sizes)
        depth = 1 + max((d for _, d in sizes), default=0)
        if size > MAX_NODES:
            raise self.error(node.start_mark, f"at most {MAX_NODES} YAML nodes (aliases expanded)", f"{size}")
        if depth > MAX_DEPTH:
            raise self.error(node.start_mark, f"values nested at most {MAX_DEPTH} levels deep (aliases expanded)",
                             f"{depth} levels")
        self.measured[id(node)] = (size, depth)
