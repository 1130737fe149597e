"""Layout audit (issue 14): modules over 400 lines, functions over 80 lines, import cycles in src/specwarp.

    python scripts/audit_layout.py [src/specwarp]
"""
import ast, os, sys, collections
root = sys.argv[1] if len(sys.argv) > 1 else "src/specwarp"
mods = {}
long_funcs = []
edges = collections.defaultdict(set)
for dp, dn, fn in os.walk(root):
    for f in fn:
        if not f.endswith(".py"): continue
        p = os.path.join(dp, f)
        src = open(p).read()
        n = src.count("\n")
        rel = os.path.relpath(p, os.path.dirname(root)).replace("/", ".")[:-3]
        if rel.endswith(".__init__"): rel = rel[:-9]
        mods[rel] = n
        t = ast.parse(src)
        for node in ast.walk(t):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                ln = node.end_lineno - node.lineno + 1
                if ln > 80: long_funcs.append((ln, p, node.name))
            if isinstance(node, ast.ImportFrom):
                if node.level:
                    base = rel.split(".")
                    if not p.endswith("__init__.py"): base = base[:-1]
                    if node.level > 1: base = base[:-(node.level-1)]
                    m = ".".join(base + ([node.module] if node.module else []))
                else:
                    m = node.module or ""
                if m.startswith("specwarp"):
                    edges[rel].add(m)
                    for a in node.names:
                        edges[rel].add(m + "." + a.name)
            if isinstance(node, ast.Import):
                for a in node.names:
                    if a.name.startswith("specwarp"): edges[rel].add(a.name)
print("modules > 400:")
for m, n in sorted(mods.items(), key=lambda x: -x[1]):
    if n > 400: print(f"  {n:5d} {m}")
print("functions > 80:")
for ln, p, name in sorted(long_funcs, reverse=True): print(f"  {ln:4d} {p}:{name}")
# cycles among modules (module-level graph only between known modules)
g = {m: {e for e in es if e in mods and e != m} for m, es in edges.items()}
# Tarjan
idx = {}; low = {}; st = []; on = set(); sccs = []; c = [0]
sys.setrecursionlimit(10000)
def sc(v):
    idx[v] = low[v] = c[0]; c[0] += 1; st.append(v); on.add(v)
    for w in g.get(v, ()):
        if w not in idx: sc(w); low[v] = min(low[v], low[w])
        elif w in on: low[v] = min(low[v], idx[w])
    if low[v] == idx[v]:
        comp = []
        while True:
            w = st.pop(); on.discard(w); comp.append(w)
            if w == v: break
        if len(comp) > 1: sccs.append(comp)
for v in list(mods):
    if v not in idx: sc(v)
print("import cycles (incl. function-level imports):")
for s in sccs: print("  ", sorted(s))
