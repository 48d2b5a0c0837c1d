// SPDX-License-Identifier: GPL-3.0-or-later
//
// Flamenco job type "Firesmoke Blender Render": a .blend with an imported FDS case,
// rendered as `blender -b FILE -f A..B` chunks (the FIRESMOKE engine or any other).
//
// Install: copy this file into the `scripts/` folder beside flamenco-manager and restart
// it; the firesmoke extension must be installed in every Worker's Blender.
//
// The VDB cache: Blender does not pack volume files into the .blend, and Flamenco's
// packing does not copy them, so the case's firesmoke_cache/ must be on storage every
// Worker sees, at the path the .blend names (import with Cache: Next to .blend, with the
// .blend on the shared storage, or Cache: Folder on it). `firesmoke_cache` (evaluated at
// submission from the scene's imports) records it, and every task first checks, on its
// Worker, that each volume's files are there, failing with a message naming the missing
// file instead of rendering empty smoke.

const JOB_TYPE = {
  label: "Firesmoke Blender Render",
  description: "Render a .blend with an FDS case (firesmoke) in chunks of frames; the VDB cache on shared storage",
  settings: [
    { key: "frames", type: "string", required: true,
      eval: "f'{C.scene.frame_start}-{C.scene.frame_end}'",
      evalInfo: { showLinkButton: true, description: "Scene frame range" },
      description: "Frame range to render. Examples: '47', '1-30', '3, 5-10, 47-327'" },
    { key: "chunk_size", type: "int32", default: 4, propargs: { min: 1 }, visible: "submission",
      description: "Frames per Blender task (Blender starts once per task and reads the case's VDBs as it goes)" },
    { key: "render_output_root", type: "string", subtype: "dir_path", required: true, visible: "submission",
      description: "Base folder of the render output (on shared storage); job-specific parts are appended" },
    { key: "add_path_components", type: "int32", required: true, default: 0, propargs: { min: 0, max: 32 },
      visible: "submission", description: "Number of path components of the blend file to use in the output path" },
    { key: "render_output_path", type: "string", subtype: "file_path", editable: false,
      eval: "str(Path(abspath(settings.render_output_root), last_n_dir_parts(settings.add_path_components), jobname, '{timestamp}', '######'))",
      description: "Final file path of the render output" },
    { key: "firesmoke_cache", type: "string", visible: "web",
      eval: "','.join(sorted({abspath(o['firesmoke_cache']) for o in C.scene.objects if o.get('firesmoke_role') == 'case' and 'firesmoke_cache' in o}))",
      description: "The VDB cache folders of the scene's FDS imports; they must be on storage every Worker sees" },
    { key: "blendfile", type: "string", required: true, description: "Path of the Blend file to render", visible: "web" },
    { key: "format", type: "string", required: true, eval: "C.scene.render.image_settings.file_format", visible: "web" },
    { key: "image_file_extension", type: "string", required: true, eval: "C.scene.render.file_extension",
      visible: "hidden", description: "File extension used when rendering images" },
  ],
};

const videoFormats = ["FFMPEG", "AVI_RAW", "AVI_JPEG"];

// Run in the Worker's Blender before the frames render: every volume's files must exist
// there (a volume sequence names its first file; the others sit beside it).
const CHECK_VDB_CACHE = [
  "import bpy, os, sys",
  "missing = sorted({bpy.path.abspath(v.filepath) for v in bpy.data.volumes",
  "                  if v.filepath and not os.path.exists(bpy.path.abspath(v.filepath))})",
  "if missing:",
  "    print('firesmoke: the VDB cache is not on this worker: ' + ', '.join(missing)",
  "          + ' (put firesmoke_cache/ on storage every worker sees)', flush=True)",
  "    sys.exit(3)",
].join("\n");

function compileJob(job) {
  const settings = job.settings;
  if (videoFormats.indexOf(settings.format) >= 0) {
    throw `This job type renders images, not "${settings.format}"`;
  }
  if (!settings.render_output_path) {
    throw "no render_output_path setting";
  }
  if (!settings.firesmoke_cache) {
    print("no firesmoke import in the scene: rendering without a VDB cache check");
  }
  const renderOutput = settings.render_output_path.replace(/{timestamp}/g, () => formatTimestampLocal(job.created));
  settings.render_output_path = renderOutput;
  for (const chunk of frameChunker(settings.frames, settings.chunk_size)) {
    const task = author.Task(`render-${chunk}`, "blender");
    task.addCommand(author.Command("blender-render", {
      exe: "{blender}",
      exeArgs: "{blenderArgs}",
      argsBefore: [],
      blendfile: settings.blendfile,
      args: [
        "--python-expr", CHECK_VDB_CACHE,
        "--render-output", renderOutput,
        "--render-format", settings.format,
        "--render-frame", chunk.replaceAll("-", ".."), // Blender's range notation
      ],
    }));
    job.addTask(task);
  }
}
