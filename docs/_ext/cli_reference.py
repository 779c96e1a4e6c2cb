"""The ``usdsomigliana-cli`` directive: the command-line reference, rendered from the parser.

``docs/cli.md`` holds only the directive; at build time it calls
:func:`usd_somigliana.cli.build_parser` and renders the program's description, its global
options and, for every subcommand, a section with its usage line, description and options,
group by group, as ``--help`` prints them. The page is made from the parser itself, so it
cannot drift from the command line.

argparse offers no public way to walk a parser, so this reads the attributes every
argparse-based documentation tool reads (``_actions``, ``_action_groups``, the subparsers
action's ``choices``) and formats options with argparse's own help formatter.
"""

from __future__ import annotations

import argparse
import os

from docutils import nodes
from docutils.parsers.rst import Directive
from sphinx.util.nodes import make_id

#: The width of the usage lines (argparse reads COLUMNS), the same on every machine.
_WIDTH = 90


def _formatter(parser: argparse.ArgumentParser) -> argparse.HelpFormatter:
    return parser._get_formatter()


def _subcommands(parser: argparse.ArgumentParser):
    """(name, help, subparser) for each subcommand, in the order the parser lists them."""
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            helps = {choice.dest: choice.help for choice in action._choices_actions}
            for name, sub in action.choices.items():
                yield name, helps.get(name, ""), sub


def _exclusive(parser: argparse.ArgumentParser) -> dict:
    """Each action of a mutually exclusive group -> the option strings of the others."""
    others = {}
    for group in parser._mutually_exclusive_groups:
        for action in group._group_actions:
            others[action] = [a.option_strings[0] for a in group._group_actions
                              if a is not action]
    return others


def _paragraphs(text: str | None) -> list[nodes.Node]:
    """Plain paragraphs of help text (argparse text is not markup: no parsing)."""
    if not text:
        return []
    return [nodes.paragraph(text=" ".join(part.split()))
            for part in text.strip().split("\n\n") if part.strip()]


def _options(parser: argparse.ArgumentParser, skip=()) -> list[nodes.Node]:
    """Every argument group of the parser as a rubric and a definition list."""
    formatter = _formatter(parser)
    exclusive = _exclusive(parser)
    out = []
    for group in parser._action_groups:
        actions = [a for a in group._group_actions
                   if a.help is not argparse.SUPPRESS
                   and not isinstance(a, argparse._SubParsersAction)
                   and a.dest not in skip]
        if not actions:
            continue
        out.append(nodes.rubric(text=group.title))
        items = nodes.definition_list()
        for action in actions:
            term = nodes.term()
            term += nodes.literal(text=formatter._format_action_invocation(action))
            definition = nodes.definition()
            help_text = formatter._expand_help(action) if action.help else ""
            if action.required and action.option_strings:
                help_text += " (required)"
            if action in exclusive:
                help_text += f" (not with {', '.join(exclusive[action])})"
            definition += _paragraphs(help_text) or [nodes.paragraph()]
            items += nodes.definition_list_item("", term, definition)
        out.append(items)
    return out


def _section(document, title: str, key: str) -> nodes.section:
    section = nodes.section()
    section["ids"].append(make_id(document.settings.env, document, "", key))
    section["names"].append(nodes.fully_normalize_name(key))
    section += nodes.title(text=title)
    document.note_implicit_target(section, section)
    return section


class CliReference(Directive):
    """``.. usdsomigliana-cli::``: the reference of every subcommand of ``usdsomigliana``."""

    has_content = False

    def run(self) -> list[nodes.Node]:
        import usd_somigliana
        from usd_somigliana.cli import build_parser

        document = self.state.document
        # The parser is built from the package's tables (parameters, kinds, ...): rebuild
        # this page whenever a module of the package changes, not only on a clean build.
        package = os.path.dirname(usd_somigliana.__file__)
        for folder, _, names in sorted(os.walk(package)):
            for name in sorted(names):
                if name.endswith(".py"):
                    document.settings.env.note_dependency(os.path.join(folder, name))
        parser = build_parser()
        columns = os.environ.get("COLUMNS")
        os.environ["COLUMNS"] = str(_WIDTH + 2)
        try:
            return self._render(document, parser)
        finally:
            if columns is None:
                del os.environ["COLUMNS"]
            else:
                os.environ["COLUMNS"] = columns

    def _render(self, document, parser) -> list[nodes.Node]:
        out: list[nodes.Node] = []
        out += _paragraphs(parser.description)
        out.append(nodes.literal_block(text=parser.format_usage().strip()))
        out += _options(parser)
        if parser.epilog:
            out.append(nodes.literal_block(text=parser.epilog.strip()))
        for name, help_text, sub in _subcommands(parser):
            section = _section(document, f"{parser.prog} {name}", f"{parser.prog}-{name}")
            section += _paragraphs(help_text[:1].upper() + help_text[1:] + "." if help_text
                                   else "")
            section += nodes.literal_block(text=sub.format_usage().strip())
            section += _paragraphs(sub.description)
            section += _options(sub)
            if sub.epilog:
                section += nodes.literal_block(text=sub.epilog.strip())
            out.append(section)
        return out


def setup(app):
    app.add_directive("usdsomigliana-cli", CliReference)
    return {"version": "1", "parallel_read_safe": True, "parallel_write_safe": True}
