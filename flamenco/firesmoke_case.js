// SPDX-License-Identifier: GPL-3.0-or-later
//
// Flamenco job type "Firesmoke FDS Case": an FDS case rendered without a .blend, by the
// headless command `python -m firesmoke_addon.render CASE.smv --frames A:B --fps F --out
// DIR/NAME_####.exr` (docs/scale.md), one command per run of consecutive frames of a chunk.
//
// Install: copy this file into the `scripts/` folder beside flamenco-manager and restart
// it. Define the two-way variable `firesmoke_python` in flamenco-manager.yaml: a Python
// 3.11 on every Worker with firesmoke's requirements (the bpy wheel, numpy) and the
// firesmoke package on its path. The case and the output folder must be on storage every
// Worker sees. A task requeued after a Worker died skips the frames that are complete
// (the command is resumable), and the camera and exposure come from the whole run, so
// every chunk renders with the same ones.

const JOB_TYPE = {
  label: "Firesmoke FDS Case",
  description: "Render an FDS case's frames with the FIRESMOKE engine, without a .blend",
  settings: [
    { key: "smv", type: "string", subtype: "file_path", required: true,
      description: "The case's .smv file, on storage every Worker sees" },
    { key: "frames", type: "string", required: true, default: "1-100",
      description: "Blender frames to render ('1-240', '1-10, 20'); frame 1 shows the run's start" },
    { key: "fps", type: "float", default: 24.0, description: "Frames per second of FDS time" },
    { key: "chunk_size", type: "int32", default: 10, propargs: { min: 1 },
      description: "Frames per task (the command imports the case once per task)" },
    { key: "render_output_path", type: "string", subtype: "file_path", required: true,
      description: "Output images: a name with # for the frame number, .exr, .png or .npy (FOLDER/NAME_####.exr)" },
    { key: "width", type: "int32", default: 640, propargs: { min: 4 }, description: "Image width (pixels)" },
    { key: "height", type: "int32", default: 360, propargs: { min: 4 }, description: "Image height (pixels)" },
    { key: "samples", type: "int32", default: 15, propargs: { min: 1 }, description: "Samples per pixel" },
    { key: "extra_args", type: "string", default: "",
      description: "More options of the headless command, as on a command line (--budget final --camera 1,2,3 ...)" },
  ],
};

// "1-4,7" -> [[1, 4], [7, 7]]: the runs of consecutive frames of a chunk (frameChunker's notation).
function frameRuns(chunk) {
  const frames = [];
  for (const part of chunk.split(",")) {
    const ends = part.trim().split("-").map((v) => parseInt(v, 10));
    for (let f = ends[0]; f <= ends[ends.length - 1]; f++) frames.push(f);
  }
  frames.sort((a, b) => a - b);
  const runs = [];
  for (const f of frames) {
    const last = runs[runs.length - 1];
    if (last && f === last[1] + 1) last[1] = f;
    else runs.push([f, f]);
  }
  return runs;
}

function compileJob(job) {
  const settings = job.settings;
  if (!/#/.test(path.basename(settings.render_output_path))) {
    throw `render_output_path ${settings.render_output_path} needs # for the frame number (NAME_####.exr)`;
  }
  if (!(settings.fps > 0)) {
    throw `fps ${settings.fps} must be > 0`;
  }
  const extra = settings.extra_args ? shellSplit(settings.extra_args) : [];
  for (const chunk of frameChunker(settings.frames, settings.chunk_size)) {
    const task = author.Task(`render-${chunk}`, "misc");
    for (const [first, last] of frameRuns(chunk)) {
      task.addCommand(author.Command("exec", {
        exe: "{firesmoke_python}",
        args: [
          "-m", "firesmoke_addon.render", settings.smv,
          "--frames", `${first}:${last}`, "--fps", `${settings.fps}`,
          "--out", settings.render_output_path,
          "--width", `${settings.width}`, "--height", `${settings.height}`, "--spp", `${settings.samples}`,
          ...extra,
        ],
      }));
    }
    job.addTask(task);
  }
}
