from setuptools import find_packages, setup

PACKAGE = 'ici_msgs_shim'

setup(
    name=PACKAGE,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    data_files=[
        ('share/ament_index/resource_index/packages', [f'resource/{PACKAGE}']),
        (f'share/{PACKAGE}', ['package.xml']),
    ],
    install_requires=['setuptools'],
    zip_safe=True,
    maintainer='ici maintainers',
    maintainer_email='maintainers@ici.invalid',
    description='The wire contract of ici: landmark observations, maps, poses and intrinsics in standard ROS 2 messages, plus bag generation, conversion and replay tools.',
    license='Apache-2.0',
    python_requires='>=3.11',
    entry_points={'console_scripts': [
        'ici-make-bag = ici_msgs_shim.make_bag:main',
        'ici-convert-vgg = ici_msgs_shim.vgg:main',
        'ici-convert-images = ici_msgs_shim.image_bag:main',
        'ici-replay = ici_msgs_shim.replay:main',
        'ici-listen = ici_msgs_shim.listen:main',
    ]},
)
