#include <cstdio>
#include <cstring>
#include <string>

#include "cli.h"
#include "tune.h"

namespace {
const char* kUsage = R"(chameleon - paint on 3D models without a UV map (adaptive unwrapping)

Usage:
  chameleon paint MESH OPS.jsonl [options]   apply operations, render, export
  chameleon view NAME MESH [--size WxH]      print a preset camera (front, back, left, right,
                                             top, bottom) framing MESH, as camera JSON
  chameleon serve [options]                  run the paint server (see chameleon serve --help)
  chameleon --help | COMMAND --help

Run `chameleon paint --help` for the operation format.
)";
}

int main(int argc, char** argv) {
  if (argc < 2 || !std::strcmp(argv[1], "--help") || !std::strcmp(argv[1], "-h") || !std::strcmp(argv[1], "help")) {
    std::fputs(kUsage, argc < 2 ? stderr : stdout);
    return argc < 2 ? 2 : 0;
  }
  chameleon::tune_allocator();
  const std::string cmd = argv[1];
  if (cmd == "paint") return chameleon::paint_main(argc - 1, argv + 1);
  if (cmd == "view") return chameleon::view_main(argc - 1, argv + 1);
  if (cmd == "serve") return chameleon::serve_main(argc - 1, argv + 1);
  std::fprintf(stderr, "chameleon: unknown command '%s'\n\n%s", cmd.c_str(), kUsage);
  return 2;
}
