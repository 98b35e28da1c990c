#!/usr/bin/env python3
"""Size bounds of the source (docs/layout.md): no function in server/ or protocol/ over
200 lines, no source file over 1300. Functions are found by their braces: a body is a '{' at
namespace depth that follows a ')' (optionally 'const', 'noexcept', '-> T', an initialiser list),
counted to its matching '}'; lambdas and nested blocks count toward the function holding them.
Prints the largest of each and exits 1 past a bound."""
import os, re, sys

MAX_FUNCTION, MAX_FILE = 200, 1300
ROOTS = ["server", "protocol"]

def strip(text):
    # Removes comments, strings and character literals, keeping line breaks.
    out, i, n = [], 0, len(text)
    while i < n:
        c = text[i]
        if text.startswith("//", i):
            j = text.find("\n", i); j = n if j < 0 else j; i = j; continue
        if text.startswith("/*", i):
            j = text.find("*/", i + 2); j = n if j < 0 else j + 2
            out.append("\n" * text.count("\n", i, j)); i = j; continue
        m = re.match(r'R"([^(\s]*)\(', text[i:i + 20]) if c == 'R' else None
        if m:
            end = ")" + m.group(1) + '"'
            j = text.find(end, i + len(m.group(0))); j = n if j < 0 else j + len(end)
            out.append('""' + "\n" * text.count("\n", i, j)); i = j; continue
        if c in "\"'":
            if c == "'" and i > 0 and (text[i - 1].isalnum()):  # digit separator 1'000
                i += 1; continue
            j = i + 1
            while j < n and text[j] != c:
                j += 2 if text[j] == "\\" else 1
            out.append(c + c); i = j + 1; continue
        out.append(c); i += 1
    return "".join(out)

def functions(path):
    text = strip(open(path, encoding="utf-8", errors="replace").read())
    res, depth_stack, i = [], [], 0
    line = 1
    for m in re.finditer(r"[{}\n]", text):
        ch = m.group(0)
        if ch == "\n":
            line += 1; continue
        if ch == "{":
            before = text[max(0, m.start() - 300):m.start()]
            kind = "block"
            if not any(k == "func" for k, _, _ in depth_stack):
                head = before.rstrip()
                if re.search(r"\b(namespace|struct|class|union|enum)\b[^;{}()]*$", head) or head.endswith("extern \"\""):
                    kind = "scope"
                elif re.search(r"(\)|\bconst|\bnoexcept|\boverride|\bfinal|->\s*[\w:<>,\s*&]+|\)\s*:\s*[\s\S]*\))\s*$", head) and not re.search(r"=\s*$", head):
                    kind = "func"
            depth_stack.append((kind, line, before.strip().split("\n")[-1][-80:]))
        else:
            if depth_stack:
                kind, start, name = depth_stack.pop()
                if kind == "func":
                    res.append((line - start + 1, start, name))
    return res

def main():
    worst_fn, worst_file, bad = [], [], False
    for root in ROOTS:
        for dp, _, fs in os.walk(root):
            for f in fs:
                if not f.endswith((".cpp", ".h")):
                    continue
                p = os.path.join(dp, f)
                n = sum(1 for _ in open(p, encoding="utf-8", errors="replace"))
                worst_file.append((n, p))
                for length, start, name in functions(p):
                    worst_fn.append((length, f"{p}:{start}", name))
    worst_fn.sort(reverse=True); worst_file.sort(reverse=True)
    print("longest functions:")
    for length, where, name in worst_fn[:8]:
        print(f"  {length:5d}  {where}  {name}")
    print("biggest files:")
    for n, p in worst_file[:5]:
        print(f"  {n:5d}  {p}")
    if worst_fn and worst_fn[0][0] > MAX_FUNCTION:
        print(f"a function is over {MAX_FUNCTION} lines"); bad = True
    if worst_file and worst_file[0][0] > MAX_FILE:
        print(f"a file is over {MAX_FILE} lines"); bad = True
    return 1 if bad else 0

if __name__ == "__main__":
    sys.exit(main())
