"""Evaluation: celpy's evaluator and runner with btexec's name scopes, fields and speed."""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping
from typing import Any, cast

import celpy
import lark
from btexec.server.cel.cost import Meter, charge_deep, install, size
from btexec.server.cel.functions import (
    _FALSE,
    _FUNCTIONS,
    _SYMBOLS,
    _TRUE,
    CALLS,
    _map_get,
    _tn,
)
from btexec.server.cel.limits import MAX_COMPREHENSION_STEPS
from btexec.server.cel.messages import BuildError, build, enum_value
from btexec.server.cel.tree import Tree, _unwrap
from btexec.server.cel.types import Names
from btexec.server.cel_values import (
    MessageTypeValue,
    MessageValue,
    field_default,
    has_field,
    type_value_name,
)
from celpy import celtypes
from celpy.evaluation import (
    Activation,
    CELEvalError,
    Evaluator,
    NameContainer,
    Referent,
)

_QUANTIFIERS = frozenset({"all", "exists", "exists_one"})
# Functions whose work grows with the size of their arguments (charged by those sizes).
_TRAVERSING = frozenset({"contains", "startsWith", "endsWith", "string", "bytes"})
_MISSING = object()
_NO_NAMES = Names()
_NO_CALLS: Mapping[str, Any] = {}  # a method call has no btexec-defined replacements
_QUANTIFIERS_2 = frozenset({"all", "exists", "exists_one", "existsOne"})
_TWO_VARIABLE = _QUANTIFIERS_2 | {"transformList", "transformMap", "transformMapEntry"}


def _variable_token(tree: Any) -> Any:
    """The name token of a comprehension variable (``i`` in ``l.all(i, v, ...)``), else None."""
    node = _unwrap(tree)
    if isinstance(node, lark.Tree) and node.data == "primary" and node.children:
        child = node.children[0]
        if isinstance(child, lark.Tree) and child.data == "ident":
            return child.children[0]
    return None


class _Variables(NameContainer):
    """The blackboard as celpy's top name scope: read per name, on demand, never copied."""

    def __init__(self, variables: Mapping[str, Any], parent: NameContainer | None) -> None:
        dict.__init__(self)
        self.parent = parent
        self.variables = variables

    def lookup(self, name: str) -> Referent | None:
        try:
            value = self.variables[name]
        except KeyError:
            return None
        referent = Referent()
        referent._value = value
        referent._value_set = True
        dict.__setitem__(self, name, referent)  # this evaluation reads it once
        return referent

    def __missing__(self, name: str) -> Referent:  # celpy's own name search (containers)
        referent = self.lookup(name)
        if referent is None:
            raise KeyError(name)
        return referent

    def clone(self) -> _Variables:  # macros clone the scope to bind their variable
        copy = _Variables(self.variables, self.parent)
        for name, referent in self.items():
            dict.__setitem__(copy, name, referent.clone())
        return copy

    def __repr__(self) -> str:
        return "<blackboard>"


class _Locals(NameContainer):
    """A comprehension's variable, in front of the enclosing scopes."""

    def __repr__(self) -> str:
        return f"<locals {list(self)}>"


class _Evaluator(Evaluator):
    """celpy's evaluator with btexec's messages, message fields, short-circuits and speed."""

    def __init__(
        self,
        ast: Tree,
        activation: Activation,
        literals: dict[int, Any],
        budget: list[int] | None = None,
        meter: Meter | None = None,
        step_costs: dict[int, int] | None = None,
        names: Names | None = None,
    ) -> None:
        self.ast = ast
        self.names = names if names is not None else _NO_NAMES
        self.base_activation = activation
        self.activation = activation
        self.level = 0
        self.literals = literals
        self.budget = budget if budget is not None else [MAX_COMPREHENSION_STEPS]
        self.meter = meter if meter is not None else Meter(1 << 62, "unmetered")
        self.step_costs = step_costs if step_costs is not None else {}
        self.step_cost = 1 + self.step_costs.get(id(ast), 1)

    def sub_evaluator(self, ast: Tree) -> _Evaluator:
        return _Evaluator(
            ast,
            self.activation,
            self.literals,
            self.budget,
            self.meter,
            self.step_costs,
            self.names,
        )

    def set_activation(self, values: Mapping[str, Any]) -> _Evaluator:
        """Binds a macro's variable in a new scope (celpy copies the whole scope instead).

        Every comprehension step passes here, so this is where the step budget is spent,
        and where the step pays for the nodes of the body it is about to evaluate.
        """
        self.meter.charge(self.step_cost)
        self.budget[0] -= 1
        if self.budget[0] < 0:
            raise CELEvalError(
                f"expression too costly: over {MAX_COMPREHENSION_STEPS} comprehension steps"
            )
        base = self.base_activation
        scope = _Locals(parent=base.identifiers)
        for name, value in values.items():
            referent = Referent()
            referent._value = value
            referent._value_set = True
            dict.__setitem__(scope, name, referent)
        activation = Activation.__new__(Activation)
        activation.identifiers = scope
        activation.functions = base.functions
        activation.package = base.package
        self.activation = activation
        return self

    # lark's dispatch, minus its visit_wrapper lookup and celpy's trace bookkeeping.
    def visit(self, tree: Tree) -> Any:
        return getattr(self, tree.data)(tree)

    _visit_tree = visit

    def visit_children(self, tree: Tree) -> list[Any]:
        return [getattr(self, c.data)(c) if isinstance(c, lark.Tree) else c for c in tree.children]

    def expr(self, tree: Tree) -> Any:
        children = tree.children
        if len(children) == 1:
            return self.visit(children[0])
        condition = self.visit(children[0])
        if isinstance(condition, CELEvalError):
            return condition
        if not isinstance(condition, celtypes.BoolType):
            return CELEvalError(
                f"no such overload: the condition of ?: is {_tn(condition)}, not bool", tree=tree
            )
        return self.visit(children[1] if condition else children[2])

    def conditionalor(self, tree: Tree) -> Any:
        return self._logical(tree, True, celtypes.logical_or, "||")

    def conditionaland(self, tree: Tree) -> Any:
        return self._logical(tree, False, celtypes.logical_and, "&&")

    def _logical(
        self, tree: Tree, decisive: bool, combine: Callable[[Any, Any], Any], symbol: str
    ) -> Any:
        """``||`` and ``&&``: a left operand that is the ``decisive`` bool is the answer
        without the right one; otherwise celpy combines both (an error on one side gives way
        to the other side's decisive value, as cel-spec says)."""
        children = tree.children
        if len(children) == 1:
            return self.visit(children[0])
        left = self.visit(children[0])
        if isinstance(left, celtypes.BoolType) and bool(left) is decisive:
            return left
        right = self.visit(children[1])
        try:
            return combine(left, right)
        except TypeError:
            return CELEvalError(f"no such overload: {_tn(left)} {symbol} {_tn(right)}", tree=tree)

    def _binary(self, tree: Tree) -> Any:
        children = tree.children
        if len(children) == 1:
            return self.visit(children[0])
        op_tree, right_tree = children
        left = self.visit(op_tree.children[0])
        right = self.visit(right_tree)
        name, symbol = _SYMBOLS[op_tree.data]
        try:
            return self.activation.functions[name](left, right)
        except TypeError as ex:
            return CELEvalError(
                f"no such overload: {_tn(left)} {symbol} {_tn(right)}", type(ex), ex.args, tree=tree
            )
        except ZeroDivisionError as ex:
            return CELEvalError("division by zero", type(ex), ex.args, tree=tree)
        except (ValueError, OverflowError) as ex:
            return CELEvalError(
                f"overflow: {_tn(left)} {symbol} {_tn(right)} is out of range",
                type(ex),
                ex.args,
                tree=tree,
            )

    relation = _binary
    addition = _binary
    multiplication = _binary

    def unary(self, tree: Tree) -> Any:
        children = tree.children
        if len(children) == 1:
            return self.visit(children[0])
        op_tree, right_tree = children
        right = self.visit(right_tree)
        if isinstance(right, CELEvalError):
            return right
        name, symbol = _SYMBOLS[op_tree.data]
        try:
            return self.activation.functions[name](right)
        except TypeError as ex:
            return CELEvalError(f"no such overload: {symbol}{_tn(right)}", type(ex), ex.args)
        except (ValueError, OverflowError) as ex:
            return CELEvalError(f"overflow: {symbol}{_tn(right)}", type(ex), ex.args)

    def member(self, tree: Tree) -> Any:
        return self.visit(tree.children[0])

    def member_dot(self, tree: Tree) -> Any:
        member_tree, name_token = cast(list[Any], tree.children)
        member = self.visit(member_tree)
        name = name_token.value
        if isinstance(member, MessageValue):
            try:
                return dict.__getitem__(member, name)
            except KeyError:
                pass
            try:
                return field_default(member.descriptor, name)
            except KeyError:
                return CELEvalError(f"no such field {name!r} on {member.type_name}", tree=tree)
        if isinstance(member, celtypes.MessageType):
            try:
                return dict.__getitem__(member, name)
            except KeyError:
                return CELEvalError(f"no such field {name!r}", tree=tree)
        if isinstance(member, CELEvalError):
            resolved = self._qualified(tree)
            return member if resolved is None else resolved
        if isinstance(member, NameContainer):
            if name in member:
                return member[name].value
            resolved = self._qualified(tree)
            if resolved is not None:
                return resolved
            return CELEvalError(f"unknown name {name!r}", tree=tree)
        if isinstance(member, type) and issubclass(member, MessageTypeValue):
            resolved = self._qualified(tree)
            if resolved is not None:
                return resolved
            return CELEvalError(f"no such enum or type {name!r} in {member.__name__}", tree=tree)
        if isinstance(member, dict):
            try:
                return dict.__getitem__(member, name)
            except KeyError:
                return CELEvalError(f"no such key {name!r} in map", tree=tree)
        return CELEvalError(f"{_tn(member)} has no fields (selecting {name!r})", tree=tree)

    def _qualified(self, tree: Tree) -> Any:
        """A message type or enum constant named by the selection chain ``tree``, else None."""
        return self.names.values.get(id(tree))

    def member_dot_arg(self, tree: Tree) -> Any:
        """all/exists/exists_one with CEL's error rules and short-circuits; the rest: celpy."""
        children: Any = tree.children
        name = children[1].value
        if name == "existsOne":
            name = "exists_one"  # cel-spec's newer spelling
        if name in _QUANTIFIERS and len(children) == 3 and len(children[2].children) == 2:
            variable, body = children[2].children
            variable = _unwrap(variable)
            if variable.data == "primary" and variable.children[0].data == "ident":
                return self._quantify(name, children[0], variable.children[0].children[0], body)
        if name in _TWO_VARIABLE and len(children) == 3:
            args = children[2].children
            first = _variable_token(args[0]) if len(args) >= 3 else None
            second = _variable_token(args[1]) if len(args) >= 3 else None
            if first is not None and second is not None:
                return self._comprehend2(name, children[0], first, second, args[2:])
        if name == "min" and len(children) == 2:
            return self._min(children[0], tree)
        enum = self.names.enums.get(id(tree))
        if enum is not None and name not in self.activation.functions:
            return self._enum_call(enum, children[2] if len(children) == 3 else None, tree)
        return super().member_dot_arg(tree)

    def _enum_call(self, enum: Any, exprlist: Any, tree: Tree | None = None) -> Any:
        """``pkg.Enum(2)``, ``pkg.Enum('NAME')``: the enum constant's int."""
        return self._enum_args(enum, self.visit(exprlist) if exprlist is not None else [])

    def _enum_args(self, enum: Any, args: Any) -> Any:
        if isinstance(args, CELEvalError):
            return args
        args = list(args or [])
        if len(args) != 1:
            return CELEvalError(f"{enum.full_name}() takes one argument")
        if isinstance(args[0], CELEvalError):
            return args[0]
        try:
            return enum_value(enum, args[0])
        except BuildError as ex:
            return CELEvalError(str(ex))

    def _comprehend2(
        self, name: str, target_tree: Tree, first: Any, second: Any, bodies: list[Tree]
    ) -> Any:
        """The two-variable comprehensions (cel-spec macros2): ``all``, ``exists``,
        ``existsOne``/``exists_one`` and ``transformList``, ``transformMap``,
        ``transformMapEntry`` with an optional filter; over a list the first variable is the
        index, over a map the key."""
        target = self.visit(target_tree)
        if isinstance(target, CELEvalError):
            return target
        if isinstance(target, MessageValue) or not isinstance(target, list | dict):
            return CELEvalError(f"no such overload: {_tn(target)}.{name}()", token=first)
        if isinstance(target, list):
            pairs = [(celtypes.IntType(i), v) for i, v in enumerate(target)]
        else:
            pairs = list(target.items())
        body = bodies[-1]
        condition = bodies[0] if len(bodies) == 2 else None
        nested = self.sub_evaluator(body)
        names = (first.value, second.value)
        if name in _QUANTIFIERS_2:
            if len(bodies) != 1:
                return CELEvalError(f"{name}() takes 3 arguments", token=first)
            return self._quantify_pairs(name, nested, names, pairs, body)
        results: list[Any] = []
        entries = celtypes.MapType()
        for key, value in pairs:
            nested.set_activation({names[0]: key, names[1]: value})
            if condition is not None:
                keep = nested.visit(condition)
                if isinstance(keep, CELEvalError):
                    return keep
                if not isinstance(keep, celtypes.BoolType):
                    return CELEvalError(
                        f"no such overload: the filter of {name}() is {_tn(keep)}, not bool"
                    )
                if not keep:
                    continue
            result = nested.visit(body)
            if isinstance(result, CELEvalError):
                return result
            if name == "transformList":
                results.append(result)
            elif name == "transformMap":
                dict.__setitem__(entries, key, result)
            else:  # transformMapEntry: the body gives a map entry
                if not isinstance(result, dict) or isinstance(result, MessageValue):
                    return CELEvalError(
                        f"no such overload: transformMapEntry() needs a map, got {_tn(result)}"
                    )
                self.meter.charge(size(result))
                for entry_key, entry_value in result.items():
                    if _map_get(entries, entry_key)[0]:
                        return CELEvalError(
                            f"transformMapEntry(): duplicate key {entry_key!r} in the result"
                        )
                    dict.__setitem__(entries, entry_key, entry_value)
        if name == "transformList":
            return celtypes.ListType(results)
        return entries

    def _quantify_pairs(
        self,
        name: str,
        nested: _Evaluator,
        names: tuple[str, str],
        pairs: list[tuple[Any, Any]],
        body: Tree,
    ) -> Any:
        bindings = ({names[0]: key, names[1]: item} for key, item in pairs)
        return self._quantified(name, nested, bindings, body)

    @staticmethod
    def _quantified(
        name: str, nested: _Evaluator, bindings: Iterable[dict[str, Any]], body: Tree
    ) -> Any:
        """all/exists/exists_one (existsOne) of ``body`` under each of ``bindings``, with CEL's
        error rules: a short-circuit wins over an error, else the first error is the result."""
        error: CELEvalError | None = None
        count = 0
        for binding in bindings:
            nested.set_activation(binding)
            value = nested.visit(body)
            if isinstance(value, CELEvalError):
                error = error or value
                continue
            if not isinstance(value, celtypes.BoolType):
                error = error or CELEvalError(
                    f"no such overload: the predicate of {name}() is {_tn(value)}, not bool"
                )
                continue
            if name == "exists" and value:
                return _TRUE
            if name == "all" and not value:
                return _FALSE
            count += bool(value)
        if error is not None:
            return error
        if name in ("exists_one", "existsOne"):
            return _TRUE if count == 1 else _FALSE
        return _TRUE if name == "all" else _FALSE

    def _min(self, target_tree: Tree, tree: Tree) -> Any:
        """celpy's ``list.min()`` extension, paying for the list it scans."""
        target = self.visit(target_tree)
        if isinstance(target, CELEvalError):
            return target
        self.meter.charge(size(target))
        try:
            return min(target)
        except (ValueError, TypeError) as ex:
            return CELEvalError(f"no such overload: {_tn(target)}.min()", type(ex), tree=tree)

    def _quantify(self, name: str, target_tree: Tree, variable: Any, body: Tree) -> Any:
        target = self.visit(target_tree)
        if isinstance(target, CELEvalError):
            return target
        if not isinstance(target, list | dict) or isinstance(target, MessageValue):
            return CELEvalError(f"no such overload: {_tn(target)}.{name}()", token=variable)
        nested = self.sub_evaluator(body)
        bindings = ({variable.value: item} for item in list(target))
        return self._quantified(name, nested, bindings, body)

    def member_index(self, tree: Tree) -> Any:
        member_tree, index_tree = tree.children
        member = self.visit(member_tree)
        index = self.visit(index_tree)
        try:
            return self.activation.functions["_[_]"](member, index)
        except (TypeError, KeyError, IndexError) as ex:
            return CELEvalError(f"no such overload: {_tn(member)}[{_tn(index)}]", type(ex))

    def primary(self, tree: Tree) -> Any:
        child = tree.children[0]
        kind = child.data
        if kind == "ident":
            return self._ident(child.children[0], tree)
        if kind == "literal":
            return self.literal(child)
        if kind == "paren_expr":
            return self.visit(child.children[0])
        if kind == "dot_ident":
            return self._root_ident(child.children[0], tree)
        if kind in ("ident_arg", "dot_ident_arg"):
            enum = self.names.enums.get(id(child))
            if enum is not None and str(child.children[0]) not in self.activation.functions:
                return self._enum_call(enum, child.children[1] if len(child.children) > 1 else None)
        return super().primary(tree)

    def _ident(self, token: Any, tree: Tree) -> Any:
        name = token.value
        activation = self.activation
        if activation.package is None:
            scope: NameContainer | None = activation.identifiers
            while scope is not None:
                referent = dict.get(scope, name)
                if referent is None and type(scope) is _Variables:
                    referent = scope.lookup(name)
                if referent is not None:
                    return referent.value
                scope = scope.parent
            function = activation.functions.get(name)
            if function is not None:
                return function
        else:
            scope = activation.identifiers
            while isinstance(scope, _Locals):  # comprehension variables shadow the container
                referent = dict.get(scope, name)
                if referent is not None:
                    return referent.value
                scope = scope.parent
            try:
                return activation.resolve_variable(name)
            except KeyError:
                pass
        resolved = self.names.values.get(id(tree))
        if resolved is not None:
            return resolved
        return CELEvalError(f"unknown blackboard key {name!r}", KeyError, (name,), tree=tree)

    def _root_ident(self, token: Any, tree: Tree) -> Any:
        """``.name``: the root scope only (no container, no comprehension variables)."""
        name = token.value
        scope: Any = self.activation.identifiers
        while isinstance(scope, _Locals):
            scope = scope.parent
        try:
            return scope.resolve_name(None, name).value
        except KeyError:
            function = self.activation.functions.get(name)
            if function is not None:
                return function
        return CELEvalError(f"unknown blackboard key {name!r}", KeyError, (name,), tree=tree)

    def member_object(self, tree: Tree) -> Any:
        """``pkg.Pose{x: 1.0}``: the message, built by ``messages.build`` (well-known types are
        their CEL values: ``google.protobuf.Int64Value{value: 1}`` is ``1``)."""
        descriptor = self.names.messages.get(id(tree))
        if descriptor is not None:
            fields: Any = {}
            if len(tree.children) == 2:
                try:
                    fields = self.visit(tree.children[1])
                except ValueError as ex:  # celpy: a field named twice
                    return CELEvalError(str(ex), tree=tree)
                if isinstance(fields, CELEvalError):
                    return fields
            for value in fields.values():
                if isinstance(value, CELEvalError):
                    return value
            charge_deep(self.meter, fields)  # converted to protobuf and back, element by element
            try:
                return build(descriptor, fields)
            except BuildError as ex:
                return CELEvalError(str(ex), tree=tree)
        kind = self.visit(tree.children[0])  # not a message type: say what it is
        if isinstance(kind, CELEvalError):
            return kind
        name = type_value_name(kind) if isinstance(kind, type) else _tn(kind)
        return CELEvalError(f"{name} is not a message type (in a message literal)", tree=tree)

    def literal(self, tree: Tree) -> Any:
        value = self.literals.get(id(tree), _MISSING)
        if value is _MISSING:
            return super().literal(tree)
        return value

    def macro_has_eval(self, exprlist: Tree) -> Any:
        target = _unwrap(exprlist.children[0]) if exprlist.children else None
        if isinstance(target, lark.Tree) and target.data == "member_dot":
            member_tree, name_token = cast(list[Any], target.children)
            member = self.visit(member_tree)
            name = name_token.value
            if isinstance(member, MessageValue):
                if dict.__contains__(member, name):
                    return _TRUE
                if has_field(member.descriptor, name):
                    return _FALSE
                return CELEvalError(f"no such field {name!r} on {member.type_name}")
            if isinstance(member, celtypes.MapType):
                return _TRUE if dict.__contains__(member, name) else _FALSE
        return super().macro_has_eval(exprlist)

    def _call(self, function: Callable[..., Any], name: str, args: list[Any], token: Any) -> Any:
        for arg in args:
            if isinstance(arg, CELEvalError):
                return arg
        if name in _TRAVERSING:
            self.meter.charge(sum(size(a) for a in args))
        elif name == "matches" and len(args) == 2:
            self.meter.charge(size(args[0]) * size(args[1]))  # re2: linear in both
        try:
            return function(*args)
        except (TypeError, AttributeError) as ex:
            types = ", ".join(_tn(a) for a in args)
            return CELEvalError(f"no such overload: {name}({types})", type(ex), token=token)
        except (ValueError, ArithmeticError, KeyError, IndexError) as ex:
            detail = str(ex.args[0]) if ex.args else type(ex).__name__
            return CELEvalError(f"{name}(): {detail[:120]}", type(ex), token=token)

    def function_eval(self, name_token: Any, exprlist: Any = None) -> Any:
        return self._named_call(name_token, (), exprlist, CALLS)

    def method_eval(self, object: Any, method_ident: Any, exprlist: Any = None) -> Any:
        return self._named_call(method_ident, (object,), exprlist, _NO_CALLS)

    def _named_call(
        self, token: Any, target: tuple[Any, ...], exprlist: Any, own: Mapping[str, Any]
    ) -> Any:
        """A call by name, `f(x)` (no target) or `x.f()` (target x): an unknown name or an
        error among the arguments is the result; `own` holds the functions btexec defines
        in place of celpy's for that form (CALLS: type(), int(), not the type class)."""
        name = token.value
        function = self.activation.functions.get(name)
        if function is None:
            return CELEvalError(f"unknown function {name!r}", KeyError, (name,), token=token)
        if isinstance(exprlist, CELEvalError):
            return exprlist
        return self._call(own.get(name, function), name, [*target, *(exprlist or [])], token)


class _Runner(celpy.InterpretedRunner):
    """celpy's interpreted runner, with the name scopes built once and variables read lazily."""

    def __init__(
        self,
        environment: celpy.Environment,
        ast: Tree,
        literals: dict[int, Any],
        nodes: int = 1,
        step_costs: dict[int, int] | None = None,
        names: Names | None = None,
    ) -> None:
        super().__init__(environment, ast, _FUNCTIONS)
        self.names = names if names is not None else _NO_NAMES
        base = self.new_activation()  # loads the environment's type annotations, once
        self.annotations = base.identifiers
        self.function_map = base.functions
        self.package = environment.package
        self.literals = literals
        self.nodes = nodes  # what one evaluation pays up front
        self.step_costs = step_costs or {}

    def evaluate(self, context: Mapping[str, Any], meter: Meter | None = None) -> Any:
        """Evaluates over ``context``, charging ``meter`` (none: unlimited, for tools)."""
        if meter is None:
            meter = Meter(1 << 62, "unmetered")
        previous = install(meter)
        try:
            meter.charge(self.nodes)
            return self._evaluate(context, meter)
        finally:
            install(previous)

    def _evaluate(self, context: Mapping[str, Any], meter: Meter) -> Any:
        activation = Activation.__new__(Activation)
        variables = _Variables(context, self.annotations)
        if type(context) is dict and any("." in name for name in context):
            # celpy's qualified names ("a.b.c": value) need its nested scopes; blackboard
            # keys are plain identifiers, so only plain dicts are looked at.
            variables.load_values({k: v for k, v in context.items() if "." in k})
        activation.identifiers = variables
        activation.functions = self.function_map
        activation.package = self.package
        return _Evaluator(
            self.ast,
            activation,
            self.literals,
            meter=meter,
            step_costs=self.step_costs,
            names=self.names,
        ).evaluate()
